"""How precise must a pick-and-place be? The oracle's success when its actions are degraded.

A policy picks and places at the argmax pixel of a 128 px heat map, so even a perfect one is
off by up to half a pixel (1.9 mm), and a trained one by a few pixels. This runs the paper's
oracle (Algorithm 1) on held-out tasks (seeds from 100,000, as ``graph-transporter evaluate``)
with its pick and place snapped to pixel centres and then shifted by Gaussian noise of a given
standard deviation in pixels, independently per coordinate, and prints success within 20
actions per object and noise level as a markdown table for docs/benchmarks.md.

Example: ``python scripts/benchmark_action_noise.py --tasks 30 --noise-px 0 1 2 4``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from gym_deformable import MAX_EPISODE_STEPS as MAX_ACTIONS
from gym_deformable import camera
from gym_deformable.env import DeformableEnv
from tqdm.auto import tqdm

from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED


def degrade(action: np.ndarray, noise_px: float, rng: np.random.Generator) -> np.ndarray:
    """Snap pick and place to their pixel centres, then add Gaussian noise (pixels, per axis)."""
    pixels = camera.table_to_pixel(action.reshape(2, 2))
    pixels = np.floor(pixels) + 0.5 + rng.normal(0.0, noise_px, size=pixels.shape)
    return camera.pixel_to_table(pixels).reshape(4)


def run(obj: str, tasks: int, noise_px: float | None, seed: int, progress: bool) -> dict[str, float]:
    """``noise_px=None``: the oracle's exact actions; otherwise snapped and noisy."""
    env = DeformableEnv(obj)
    rng = np.random.default_rng(seed)
    solved_lengths: list[int] = []
    label = "exact" if noise_px is None else f"{noise_px:g} px"
    for k in tqdm(range(tasks), desc=f"{obj} {label}", disable=not progress, leave=False):
        _, info = env.reset(seed=EVAL_SEED + k)
        solved, n = bool(info["is_success"]), 0
        while not solved and n < MAX_ACTIONS:
            action = np.asarray(env.oracle_action(), dtype=np.float64)
            if noise_px is not None:
                action = degrade(action, noise_px, rng)
            _, _, solved, _, info = env.step(action)
            n += 1
        if solved:
            solved_lengths.append(n)
    env.close()
    return {
        "success": len(solved_lengths) / tasks,
        "mean_actions": float(np.mean(solved_lengths)) if solved_lengths else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", type=int, default=30, help="held-out tasks per object and level")
    parser.add_argument(
        "--noise-px", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0], help="noise std levels (pixels)"
    )
    parser.add_argument("--objects", nargs="+", default=["rope", "ring"], choices=["rope", "ring"])
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args()
    if args.tasks < 1 or any(s < 0 for s in args.noise_px):
        parser.error("--tasks must be >= 1 and --noise-px values >= 0")

    t0 = time.perf_counter()
    mm = camera.METERS_PER_PIXEL * 1000
    rows = []
    for obj in args.objects:
        for level in [None, *args.noise_px]:
            r = run(obj, args.tasks, level, args.seed, not args.no_progress)
            name = "exact (not snapped)"
            if level is not None:
                name = f"snapped, noise {level:g} px ({level * mm:.1f} mm)"
            rows.append(f"| {obj} | {name} | {r['success']:.0%} | {r['mean_actions']:.1f} |")
    print(f"Oracle with degraded actions, {args.tasks} held-out tasks per row (seeds from {EVAL_SEED}):\n")
    print("| object | actions | success within 20 | mean actions (solved) |")
    print("|---|---|---|---|")
    print("\n".join(rows))
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
