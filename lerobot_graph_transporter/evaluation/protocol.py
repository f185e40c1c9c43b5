"""What every evaluation shares: the objects' env ids, the held-out tasks' first seed, and the
scales ``reproduce`` runs at. Kept free of torch and lerobot so that the command line's argument
parsers (whose help lists these values) start fast."""

from __future__ import annotations

from dataclasses import dataclass

ENV_TASKS = {"rope": "Rope-v0", "ring": "RopeRing-v0"}
EVAL_SEED = 100_000
"""First seed of the held-out tasks: far from the dataset's seeds, the same for every model."""


@dataclass(frozen=True)
class Preset:
    tasks_per_object: int
    steps: int
    batch_size: int
    eval_episodes: int
    detector_steps: int = 1500
    workers: int = 2
    train_jobs: int = 2  # models trained at once, the cores shared out (lerobot_runs.train_side_by_side)
    eval_jobs: int = 2  # lerobot-eval runs at once, one object of one row each, the cores shared out
    eval_batch_size: int = 2  # lerobot-eval runs this many envs in parallel processes
    seed: int = 0
    eval_seed: int = EVAL_SEED


PRESETS = {
    # The README's main command: a few dozen tasks and a short training, <= 15 min on 2 cores.
    "demo": Preset(tasks_per_object=16, steps=100, batch_size=4, eval_episodes=4, detector_steps=200),
    # The paper's experiment: 1000 tasks, 100 held-out tasks per object.
    "paper": Preset(tasks_per_object=500, steps=6000, batch_size=8, eval_episodes=100),
}
