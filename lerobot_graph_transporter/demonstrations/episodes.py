"""Running the oracle on one task, and the per-episode files that make generation resumable.

Each finished task is written atomically (temp file + rename) as one ``.npz`` in the staging
folder, so an interrupted run loses at most the tasks in flight, and the LeRobotDataset is
assembled from these files only once all tasks are done (LeRobot's parquet writer keeps its file
open until ``finalize()``; a killed process would corrupt it).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from lerobot_graph_transporter.demonstrations.dagger import Behaviour, actor_for
from lerobot_graph_transporter.demonstrations.plan import TaskSpec

STATUS_KEPT = "kept"
STATUS_DROPPED = "dropped"  # no draw of this slot was solvable by the oracle within budget


@dataclass
class EpisodeResult:
    task: TaskSpec
    status: str
    n_actions: int
    final_distance: float
    seconds: float
    skipped: int = 0  # draws of this slot already solved at reset
    dropped: int = 0  # draws of this slot the oracle did not solve
    solved: bool = True  # False only for a behaviour policy's rollout that ran out of actions
    goal_shape: str | None = None  # the env's draw (tasks.sample_task), for per-shape metrics
    top: np.ndarray | None = None  # (T, H, W, 3) uint8, the image before each action
    goal: np.ndarray | None = None  # (H, W, 3) uint8
    actions: np.ndarray | None = None  # (T, 4) float32
    env_state: np.ndarray | None = None  # (T, D) float32

    def meta(self) -> dict:
        return {
            "task": asdict(self.task),
            "status": self.status,
            "n_actions": self.n_actions,
            "final_distance": self.final_distance,
            "seconds": self.seconds,
            "skipped": self.skipped,
            "dropped": self.dropped,
            "solved": self.solved,
            "goal_shape": self.goal_shape,
        }


_ENV_CACHE: dict[tuple[str, tuple[str, ...] | None, str], object] = {}


def _env_for(obj: str, goal_shapes: tuple[str, ...] | None = None, bead_colors: str = "uniform"):
    """One env per object (and goal-shape subset) per process: building the PyBullet world once
    saves start-up time; ``reset(seed=...)`` rebuilds the task, so results do not depend on what
    ran before."""
    key = (obj, goal_shapes, bead_colors)
    if key not in _ENV_CACHE:
        from gym_deformable.env import DeformableEnv

        _ENV_CACHE[key] = DeformableEnv(object=obj, goal_shapes=goal_shapes, bead_colors=bead_colors)
    return _ENV_CACHE[key]


@functools.cache
def goal_shape_at(obj: str, seed: int, goal_shapes: tuple[str, ...] | None = None) -> str:
    """The goal shape of the task ``obj``'s env (drawing from ``goal_shapes``) poses at ``seed``:
    the shape of an episode recorded before episodes kept theirs (``EpisodeResult.goal_shape``),
    or of a held-out task of lerobot-eval (which keeps none). Kept per process: several
    evaluations of one run's rows share their tasks."""
    env = _env_for(obj, goal_shapes)
    env.reset(seed=seed)
    return env.task_plan.shape


@functools.cache
def oracle_episode_at(
    obj: str, seed: int, goal_shapes: tuple[str, ...] | None = None, max_actions: int = 20
) -> tuple[int | None, str]:
    """(``oracle_length_at``, ``goal_shape_at``) of one task from one env reset: a table of
    lengths per shape needs both, and each reset costs about 0.3 s."""
    env = _env_for(obj, goal_shapes)
    _, info = env.reset(seed=seed)
    shape = env.task_plan.shape
    for n in range(max_actions + 1):
        if info["is_success"]:
            return n, shape
        if n < max_actions:
            _, _, _, _, info = env.step(env.oracle_action())
    return None, shape


def oracle_length_at(
    obj: str, seed: int, goal_shapes: tuple[str, ...] | None = None, max_actions: int = 20
) -> int | None:
    """How many actions the oracle takes on the task ``obj``'s env poses at ``seed`` (0: solved
    at reset; None: not within ``max_actions``): how long a held-out task is, which lerobot-eval
    does not say. Unlike ``run_task`` the draw is never replaced, so the length is that task's."""
    return oracle_episode_at(obj, seed, goal_shapes, max_actions)[0]


MAX_ATTEMPTS = 8


def run_task(
    task: TaskSpec,
    max_actions: int = 20,
    max_attempts: int = MAX_ATTEMPTS,
    behaviour: Behaviour | None = None,
) -> EpisodeResult:
    """Solve one task slot with the oracle (the paper's Algorithm 1), recording every frame.

    A draw that is already solved at reset is skipped, one the oracle cannot solve within
    ``max_actions`` is dropped, and the slot draws again (seeds derived from the slot's), so
    every split keeps its planned size and the paper's 400/50/50 holds exactly.

    With ``behaviour`` the checkpoint acts instead (the oracle with probability
    ``oracle_share``, drawn from the task's seed) and every frame's label is still the oracle's
    action for that state; the rollout is kept whether or not it solves the task."""
    import time

    from lerobot_graph_transporter.demonstrations.plan import task_seed

    start = time.perf_counter()
    env = _env_for(task.object, task.goal_shapes, task.bead_colors)
    actor = None if behaviour is None else actor_for(behaviour)
    skipped = dropped = 0
    info: dict = {}
    for attempt in range(max_attempts):
        seed = task.seed if attempt == 0 else task_seed(task.seed, attempt)
        obs, info = env.reset(seed=seed)
        if info["is_success"]:
            skipped += 1
            continue
        tops, actions, states = [], [], []
        goal = obs["pixels"]["goal"].copy()
        if actor is not None:
            actor.reset()
        coin = np.random.default_rng(seed)
        for _ in range(max_actions):
            oracle = env.oracle_action()
            tops.append(obs["pixels"]["top"].copy())
            states.append(obs["environment_state"].copy())
            actions.append(np.asarray(oracle, dtype=np.float32))
            if actor is not None and coin.random() >= behaviour.oracle_share:
                executed = actor(obs)
            else:
                executed = oracle
            obs, _, terminated, _, info = env.step(executed)
            if info["is_success"] or terminated:
                break
        if not info["is_success"] and actor is None:
            dropped += 1
            continue
        return EpisodeResult(
            replace(task, seed=seed),
            STATUS_KEPT,
            len(actions),
            float(info["distance"]),
            time.perf_counter() - start,
            skipped=skipped,
            dropped=dropped,
            solved=bool(info["is_success"]),
            goal_shape=env.task_plan.shape,
            top=np.stack(tops),
            goal=goal,
            actions=np.stack(actions),
            env_state=np.stack(states),
        )
    return EpisodeResult(
        task,
        STATUS_DROPPED,
        0,
        float(info.get("distance", np.nan)),
        time.perf_counter() - start,
        skipped=skipped,
        dropped=dropped,
    )


def episode_path(staging: Path, index: int) -> Path:
    return staging / f"task_{index:06d}.npz"


def save_episode_file(staging: Path, result: EpisodeResult) -> Path:
    path = episode_path(staging, result.task.index)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    arrays: dict[str, np.ndarray] = {"meta": np.frombuffer(json.dumps(result.meta()).encode(), np.uint8)}
    if result.status == STATUS_KEPT:
        arrays.update(top=result.top, goal=result.goal, actions=result.actions, env_state=result.env_state)
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_episode_meta(path: Path) -> dict:
    with np.load(path) as data:
        return json.loads(data["meta"].tobytes().decode())


def load_episode_file(path: Path) -> dict:
    with np.load(path) as data:
        out = {key: data[key] for key in data.files if key != "meta"}
        out["meta"] = json.loads(data["meta"].tobytes().decode())
    return out


def finished_indices(staging: Path) -> set[int]:
    """Tasks whose file is complete; half-written temp files are ignored (and cleaned)."""
    done = set()
    for path in staging.glob("task_*.npz.tmp*"):
        path.unlink(missing_ok=True)
    for path in staging.glob("task_*.npz"):
        try:
            done.add(int(path.stem.split("_")[1]))
        except ValueError:
            continue
    return done
