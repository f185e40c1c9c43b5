"""LeRobot ``EnvConfig`` for the PyBullet rope / ring env (``--env.type=deformable``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from gym_deformable.camera import IMAGE_SIZE
from gym_deformable.objects import check_bead_colors
from gym_deformable.state import ENV_STATE_DIM
from gym_deformable.tasks import goal_shapes_for
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import FreezeAfterEpisodeEnd

from lerobot_graph_transporter.config_errors import reported

TASKS = ("Rope-v0", "RopeRing-v0")


@EnvConfig.register_subclass("deformable")
@dataclass
class DeformableEnvConfig(EnvConfig):
    """``lerobot-eval --env.type=deformable --env.task=Rope-v0`` (or ``RopeRing-v0``).

    The gym id is ``gym_deformable/<task>``; LeRobot imports ``gym_deformable`` when needed.
    ``episode_length`` is the paper's budget of 20 pick-and-place actions. ``goal_shapes``
    (``--env.goal_shapes='[N]'``) draws the goals from those of the object's shapes only (rope:
    line, L, V, N, random; ring: circle, square, moved, random), to measure one kind of goal on
    its own; left out, the paper's mix and the usual held-out tasks. ``bead_colors``
    (``--env.bead_colors=hue``) renders every bead in its own hue, the same tasks and physics as the
    paper's one-colour object (``uniform``), for a model trained on ``generate --bead-colors hue``.
    """

    task: str | None = "Rope-v0"
    fps: int = 2
    episode_length: int = 20
    goal_shapes: list[str] | None = None
    bead_colors: str = "uniform"
    render_mode: str = "rgb_array"
    # The images are named as the policy reads them, not ``pixels/top`` as LeRobot's own envs do:
    # ``--eval.recording=true`` makes these names a LeRobotDataset's features, which may not hold a
    # '/', and fills an image feature only under the name ``observation.images.<camera>``; the state
    # keeps the env's own key, which the recording reads from the observation as it is.
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
            **{
                f"observation.images.{camera}": PolicyFeature(
                    type=FeatureType.VISUAL, shape=(IMAGE_SIZE, IMAGE_SIZE, 3)
                )
                for camera in ("top", "goal")
            },
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            "action": "action",
            "observation.images.top": "observation.images.top",
            "observation.images.goal": "observation.images.goal",
            "environment_state": "observation.environment_state",
        }
    )

    def __post_init__(self) -> None:
        with reported("DeformableEnvConfig"):  # draccus would drop the reason
            if self.task not in TASKS:
                raise ValueError(f"--env.task must be one of {TASKS}, got {self.task!r}")
            if self.episode_length < 1:
                raise ValueError(f"--env.episode_length must be >= 1, got {self.episode_length}")
            if self.goal_shapes is not None:
                goal_shapes_for(self.task == "RopeRing-v0", self.goal_shapes)
            check_bead_colors(self.bead_colors, "--env.bead_colors")

    @property
    def package_name(self) -> str:
        return "gym_deformable"

    @property
    def gym_kwargs(self) -> dict:
        kwargs: dict = {"render_mode": self.render_mode, "max_episode_steps": self.episode_length}
        if self.goal_shapes is not None:
            kwargs["goal_shapes"] = list(self.goal_shapes)
        if self.bead_colors != "uniform":
            kwargs["bead_colors"] = self.bead_colors
        return kwargs

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """As LeRobot's default, but each sub-env freezes after its episode ends.

        Without the freeze, a finished sub-env in a batch is auto-reset and keeps simulating
        (and adding rewards) until the slowest sub-env is done; frozen, it costs nothing and the
        sum of rewards stays minus the number of actions the episode used.
        """

        def make_one() -> gym.Env:
            import gym_deformable  # noqa: F401  (registers the gym ids, also in worker processes)

            env = gym.make(self.gym_id, disable_env_checker=self.disable_env_checker, **self.gym_kwargs)
            return FreezeAfterEpisodeEnd(env)

        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        extra: dict = {"context": "forkserver"} if env_cls is gym.vector.AsyncVectorEnv else {}
        vec = env_cls(
            [make_one for _ in range(n_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
            **extra,
        )
        return {self.type: {0: vec}}
