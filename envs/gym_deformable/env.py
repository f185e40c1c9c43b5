"""``DeformableEnv``: goal-conditioned rope / rope-ring rearrangement with pick-and-place.

One PyBullet client (``p.DIRECT``) per instance, so several envs can live in one process. Each
``step`` is one pick-and-place executed by the suction arm (robot.py); observations are the
current and goal top-down images (camera.py) plus the packed ``environment_state`` (state.py);
``obs_type="pixels_depth_state"`` adds both images' heights above the table under ``"depth"``
(the camera is RGB-D; LeRobot's observation preprocessing takes uint8 images only, so its
``--env.type=deformable`` keeps to ``pixels_state``).

Reward: -1.0 for every action (so an episode's return is minus the number of actions it used,
which is what ``lerobot-eval`` reports as ``sum_reward``); success is ``info["is_success"]`` and
``terminated``, the distance is in ``info["distance"]``. ``terminated`` = success; ``truncated`` is
always False here, the registered ``TimeLimit`` (20 steps) truncates.

Actions are ``[pick_x, pick_y, place_x, place_y]`` in table metres. A NaN/inf action raises
``ValueError``; a finite action outside the workspace is clipped into it and reported with
``info["action_clipped"] = True``.

``goal_shapes`` (a make kwarg, e.g. ``gym.make("gym_deformable/Rope-v0", goal_shapes=["N"])``)
draws the goals from a subset of the object's shapes (``tasks.ROPE_SHAPES`` / ``RING_SHAPES``);
left out, the paper's mix, and the same tasks per seed as before the kwarg existed.
``bead_colors="hue"`` (a make kwarg; ``objects.BEAD_COLORS``) renders every bead in its own hue
instead of the paper's one colour: the same tasks and physics, an object whose beads the images
tell apart (what a marked rope would give; docs/benchmarks.md section 3).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p
from gymnasium import spaces

from gym_deformable import oracle as oracle_lib
from gym_deformable.camera import (
    CAMERA_HEIGHT,
    IMAGE_SIZE,
    PAPER_METERS_PER_PIXEL,
    SUCCESS_THRESHOLD_M,
    WORKSPACE_BOUNDS,
    heights_above_table,
    render_top_down,
)
from gym_deformable.objects import PHYSICS, BeadChain, check_bead_colors
from gym_deformable.robot import (
    CRUMPLE_SETTLE_STEPS,
    FreeSuction,
    SuctionArm,
    settle,
)
from gym_deformable.state import ENV_STATE_DIM, pack_environment_state
from gym_deformable.tasks import (
    BEAD_SPACING,
    RING_BEADS,
    ROPE_BEADS,
    TaskPlan,
    goal_shapes_for,
    inside_workspace,
    random_perturbation,
    sample_task,
)

OBJECTS: dict[str, tuple[int, bool]] = {"rope": (ROPE_BEADS, False), "ring": (RING_BEADS, True)}
TASK_DESCRIPTIONS: dict[str, str] = {
    "rope": "rearrange the rope to match the goal image",
    "ring": "rearrange the rope ring to match the goal image",
}
"""The language task of each object: LeRobot's rollout reads ``task`` / ``task_description``."""
OBS_TYPES: tuple[str, ...] = ("pixels_state", "pixels_depth_state", "state")
TIME_STEP: float = 1.0 / 240.0
TABLE_HALF: tuple[float, float] = (0.5, 0.5)
TABLE_CENTER: tuple[float, float] = (0.4, 0.0)
TABLE_COLOR: tuple[float, float, float, float] = (0.82, 0.82, 0.78, 1.0)
STATE_MARGIN: float = 0.01
"""Sampled initial / goal configurations keep every bead this far inside the workspace."""
MIN_INITIAL_DISTANCE: float = 2.0 * SUCCESS_THRESHOLD_M
"""A sampled initial configuration must be at least this far from its goal (metres)."""
SPACING_TOLERANCE: float = 0.3
"""Explicit ``options`` configurations must have consecutive beads within 30 % of rest length."""


class DeformableEnv(gym.Env):
    """Rearrange a rope (24 beads) or a rope ring (32 beads) into the configuration shown in the
    goal image, one suction pick-and-place per step (Graph-Transporter, Deng et al.)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        object: str = "rope",  # noqa: A002 - name fixed by the gym registration kwargs
        render_mode: str | None = "rgb_array",
        image_size: int = IMAGE_SIZE,
        obs_type: str = "pixels_state",
        goal_shapes: Sequence[str] | None = None,
        bead_colors: str = "uniform",
    ) -> None:
        if object not in OBJECTS:
            raise ValueError(f"object must be one of {sorted(OBJECTS)}, got {object!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        if not isinstance(image_size, (int, np.integer)) or image_size < 16:
            raise ValueError(f"image_size must be an int >= 16, got {image_size!r}")
        check_bead_colors(bead_colors)
        self.bead_colors = bead_colors
        self.object = object
        self.render_mode = render_mode
        self.image_size = int(image_size)
        self.obs_type = obs_type
        self.n_beads, self.is_ring = OBJECTS[object]
        # None: the paper's mix of goal shapes; a subset draws only those (targeted data, per-shape
        # evaluation); checked here so a typo fails at make time, not at the first reset.
        self.goal_shapes = None if goal_shapes is None else goal_shapes_for(self.is_ring, goal_shapes)

        lo = WORKSPACE_BOUNDS[:, 0].astype(np.float32)
        hi = WORKSPACE_BOUNDS[:, 1].astype(np.float32)
        self.action_space = spaces.Box(
            low=np.concatenate([lo, lo]), high=np.concatenate([hi, hi]), dtype=np.float32
        )
        state_space = spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32)
        if obs_type != "state":
            img = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
            spaces_by_key: dict[str, spaces.Space] = {
                "pixels": spaces.Dict({"top": img, "goal": img}),
                "environment_state": state_space,
            }
            if obs_type == "pixels_depth_state":
                height = spaces.Box(0.0, CAMERA_HEIGHT, (self.image_size, self.image_size), np.float32)
                spaces_by_key["depth"] = spaces.Dict({"top": height, "goal": height})
            self.observation_space = spaces.Dict(spaces_by_key)
        else:
            self.observation_space = spaces.Dict({"environment_state": state_space})

        self.client = p.connect(p.DIRECT)
        self._build_world()
        self.goal_xy = self.chain.xy()
        self.goal_image = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        self.goal_heights = np.zeros((self.image_size, self.image_size), np.float32)
        self.task_plan: TaskPlan | None = None
        self.n_actions = 0

    # --- world --------------------------------------------------------------------------------
    def _build_world(self) -> None:
        c = self.client
        physics = PHYSICS[self.object]
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.8, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=TIME_STEP,
            numSolverIterations=physics.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        half = [TABLE_HALF[0], TABLE_HALF[1], 0.01]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_COLOR, physicsClientId=c)
        self.table = p.createMultiBody(
            0, col, vis, [TABLE_CENTER[0], TABLE_CENTER[1], -0.01], physicsClientId=c
        )
        p.changeDynamics(self.table, -1, lateralFriction=physics.table_friction, physicsClientId=c)
        self.robot = SuctionArm(c)
        self.free_suction = FreeSuction(c)
        self.chain = BeadChain(c, self.n_beads, self.is_ring, physics, colors=self.bead_colors)

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = None

    # --- helpers ------------------------------------------------------------------------------
    def _validate_xy(self, name: str, xy: Any) -> np.ndarray:
        arr = np.asarray(xy, dtype=np.float64)
        if arr.shape != (self.n_beads, 2):
            raise ValueError(f"options[{name!r}] must have shape ({self.n_beads}, 2), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"options[{name!r}] contains NaN or inf")
        if not inside_workspace(arr):
            raise ValueError(f"options[{name!r}] has beads outside the workspace {WORKSPACE_BOUNDS.tolist()}")
        chain = np.vstack([arr, arr[:1]]) if self.is_ring else arr
        d = np.linalg.norm(np.diff(chain, axis=0), axis=1)
        if np.any(np.abs(d - BEAD_SPACING) > SPACING_TOLERANCE * BEAD_SPACING):
            raise ValueError(
                f"options[{name!r}]: consecutive beads must be about {BEAD_SPACING:.4f} m apart "
                f"(found {d.min():.4f}..{d.max():.4f})"
            )
        return arr

    def _place(self, xy: np.ndarray) -> None:
        self.chain.set_xy(xy)
        settle(self.client, self.chain)

    def _crumple(self, n: int) -> None:
        """``n`` random pick-places; only the last one waits for the chain to settle fully."""
        for k in range(n):
            i, target = random_perturbation(self.np_random, self.chain.xy())
            steps = self.chain.physics.settle_max_steps if k == n - 1 else CRUMPLE_SETTLE_STEPS
            self.free_suction.move_bead(self.chain, i, target, settle_steps=steps)

    def _render(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The RGB image, and the heights above the table when the observation has depth."""
        rgb, depth, _ = render_top_down(
            self.client, self.image_size, with_depth=self.obs_type == "pixels_depth_state"
        )
        return rgb, None if depth is None else heights_above_table(depth)

    def _sample_goal(self) -> TaskPlan:
        for _ in range(50):
            plan = sample_task(self.np_random, self.is_ring, self.goal_shapes)
            self._place(plan.goal_template)
            self._crumple(plan.goal_perturbations)
            if inside_workspace(self.chain.xy(), STATE_MARGIN):
                return plan
        raise RuntimeError("could not sample a goal inside the workspace")

    def _sample_initial(self, plan: TaskPlan) -> None:
        start = self.goal_xy + plan.start_offset
        for _ in range(50):
            self._place(start if inside_workspace(start, STATE_MARGIN) else self.goal_xy)
            self._crumple(plan.n_perturbations)
            extra = 0
            while (
                oracle_lib.configuration_distance(self.chain.xy(), self.goal_xy, self.is_ring)
                < MIN_INITIAL_DISTANCE
                and extra < 5
            ):
                self._crumple(1)
                extra += 1
            cur = self.chain.xy()
            if inside_workspace(cur, STATE_MARGIN) and (
                oracle_lib.configuration_distance(cur, self.goal_xy, self.is_ring) >= MIN_INITIAL_DISTANCE
            ):
                return
        raise RuntimeError("could not sample an initial configuration inside the workspace")

    def _info(self, pick_succeeded: bool, action_clipped: bool) -> dict[str, Any]:
        dist = oracle_lib.configuration_distance(self.chain.xy(), self.goal_xy, self.is_ring)
        return {
            "is_success": bool(dist < SUCCESS_THRESHOLD_M),
            "distance": float(dist),
            "distance_px": float(dist / PAPER_METERS_PER_PIXEL),
            "pick_succeeded": bool(pick_succeeded),
            "action_clipped": bool(action_clipped),
            "n_actions": int(self.n_actions),
        }

    def _obs(self) -> dict[str, Any]:
        state = pack_environment_state(self.chain.xy(), self.goal_xy, self.is_ring)
        if self.obs_type == "state":
            return {"environment_state": state}
        rgb, heights = self._render()
        obs: dict[str, Any] = {
            "pixels": {"top": rgb, "goal": self.goal_image.copy()},
            "environment_state": state,
        }
        if heights is not None:
            obs["depth"] = {"top": heights, "goal": self.goal_heights.copy()}
        return obs

    # --- gym API ------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start a task. ``options`` may pose it explicitly: ``{"initial_xy": (n, 2),
        "goal_xy": (n, 2)}`` (either or both, table metres, beads one rest length apart);
        whatever is missing is sampled (a given goal's ``task_plan.shape`` is ``"given"``, its
        crumpling still drawn). The goal image is rendered from the settled goal."""
        super().reset(seed=seed)
        # Callers' own markers (LeRobot's rollout passes ``lerobot_new_rollout``) are ignored;
        # any other unknown key is a typo worth an error.
        options = {k: v for k, v in (options or {}).items() if not str(k).startswith("lerobot_")}
        unknown = set(options) - {"initial_xy", "goal_xy"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: initial_xy, goal_xy")
        initial = (
            self._validate_xy("initial_xy", options["initial_xy"])
            if options.get("initial_xy") is not None
            else None
        )
        goal = (
            self._validate_xy("goal_xy", options["goal_xy"]) if options.get("goal_xy") is not None else None
        )
        # Rebuild the world (about 50 ms) rather than restoreState: solver caches and
        # constraint ids left by earlier episodes would otherwise break seeded determinism.
        self._build_world()
        if goal is None:
            plan = self._sample_goal()
        else:
            self._place(goal)
            plan = sample_task(self.np_random, self.is_ring, self.goal_shapes)
            plan.shape, plan.start_offset = "given", np.zeros(2)  # not the sampled shape's goal
        self.task_plan = plan
        self.goal_xy = self.chain.xy()
        if self.obs_type != "state" or self.render_mode == "rgb_array":
            self.goal_image, heights = self._render()
            if heights is not None:
                self.goal_heights = heights
        if initial is None:
            self._sample_initial(plan)
        else:
            self._place(initial)
        self.n_actions = 0
        return self._obs(), self._info(True, False)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Execute one pick-and-place ``[pick_x, pick_y, place_x, place_y]`` (metres)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (4,):
            raise ValueError(f"action must have 4 values [pick_x, pick_y, place_x, place_y], got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        lo = self.action_space.low.astype(np.float64)
        hi = self.action_space.high.astype(np.float64)
        clipped = np.clip(a, lo, hi)
        action_clipped = bool(np.any(clipped != a))
        result = self.robot.pick_place(self.chain, clipped[:2], clipped[2:])
        self.n_actions += 1
        info = self._info(result.pick_succeeded, action_clipped)
        info["reachable"] = bool(result.reachable)
        reward = -1.0  # a cost per action: an episode's return is minus the actions it used
        return self._obs(), reward, info["is_success"], False, info

    def render(self) -> np.ndarray | None:
        """The current top-down RGB image (uint8 (H, W, 3))."""
        if self.render_mode is None:
            return None
        return self._render()[0]

    @property
    def task_description(self) -> str:
        return TASK_DESCRIPTIONS[self.object]

    @property
    def task(self) -> str:
        return TASK_DESCRIPTIONS[self.object]

    # --- oracle / introspection ------------------------------------------------------------
    def oracle_action(self) -> np.ndarray:
        """The paper's Algorithm 1 for the current state: float32 ``[pick_xy, place_xy]``."""
        pick, place = oracle_lib.oracle_action(self.chain.xy(), self.goal_xy, self.is_ring)
        a = np.concatenate([pick, place])
        return np.clip(a, self.action_space.low, self.action_space.high).astype(np.float32)

    def bead_positions(self) -> np.ndarray:
        """Current bead centres ``(n, 3)`` in metres (for tests and diagnostics)."""
        return self.chain.positions()

    def constraint_errors(self) -> np.ndarray:
        """Stretch of every chain constraint in metres (for stability checks)."""
        return self.chain.constraint_errors()
