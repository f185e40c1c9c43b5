"""Benchmark the gym_deformable env: oracle success, sequence lengths, throughput, stability.

Runs the paper's oracle (Algorithm 1) on N seeded tasks per object with the full env (arm,
suction, rendering of 128 px images), then a long random-action stability check, and prints a
markdown block for docs/benchmarks.md.

Example: ``python scripts/benchmark_env.py --tasks 100 --object both --seed 0``
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import shlex
import sys
import time

import numpy as np
from gym_deformable.camera import render_top_down
from gym_deformable.env import DeformableEnv

MAX_ACTIONS = 20


def run_oracle(obj: str, tasks: int, seed: int) -> dict[str, float | list[int] | int]:
    """Oracle episodes; returns success, lengths (actions until success, or 20) and timings."""
    env = DeformableEnv(obj)
    lengths: list[int] = []
    successes = 0
    step_time = 0.0
    n_steps = 0
    reset_time = 0.0
    missed = 0
    for k in range(tasks):
        t = time.perf_counter()
        _, info = env.reset(seed=seed + k)
        reset_time += time.perf_counter() - t
        solved = bool(info["is_success"])
        n = 0
        while not solved and n < MAX_ACTIONS:
            t = time.perf_counter()
            _, _, solved, _, info = env.step(env.oracle_action())
            step_time += time.perf_counter() - t
            n_steps += 1
            n += 1
            missed += int(not info["pick_succeeded"])
        successes += int(solved)
        lengths.append(n)
    t = time.perf_counter()
    for _ in range(50):
        render_top_down(env.client)
    render_ms = (time.perf_counter() - t) / 50 * 1000
    env.close()
    return {
        "success": successes / tasks,
        "lengths": lengths,
        "actions_per_s": n_steps / step_time if step_time else float("nan"),
        "reset_s": reset_time / tasks,
        "render_ms": render_ms,
        "missed_picks": missed,
        "end_to_end_actions_per_s": n_steps / (step_time + reset_time),
    }


def stability(obj: str, n_actions: int, seed: int) -> dict[str, float]:
    """Random actions (uniform over the workspace, half of them picking a bead) and the worst
    bead excursion, constraint stretch and NaN count seen."""
    env = DeformableEnv(obj, obs_type="state")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    worst_stretch = 0.0
    min_z = np.inf
    max_z = -np.inf
    outside = 0
    nan = 0
    t = time.perf_counter()
    lo, hi = env.action_space.low, env.action_space.high
    for i in range(n_actions):
        # Every draw from the seeded generator, so that a setting's worst stretch can be rerun.
        a = rng.uniform(lo, hi).astype(np.float32) if i % 2 else None
        if a is None:
            pos = env.bead_positions()
            a = np.concatenate(
                [
                    pos[rng.integers(len(pos)), :2],
                    rng.uniform(env.action_space.low[:2], env.action_space.high[:2]),
                ]
            ).astype(np.float32)
        env.step(a)
        pos = env.bead_positions()
        nan += int(not np.all(np.isfinite(pos)))
        worst_stretch = max(worst_stretch, float(env.constraint_errors().max()))
        min_z, max_z = min(min_z, float(pos[:, 2].min())), max(max_z, float(pos[:, 2].max()))
        outside += int(np.any(np.abs(pos[:, 0] - 0.4) > 0.5) or np.any(np.abs(pos[:, 1]) > 0.5))
    elapsed = time.perf_counter() - t
    env.close()
    return {
        "stretch": worst_stretch,
        "min_z": min_z,
        "max_z": max_z,
        "nan": nan,
        "off_table": outside,
        "actions_per_s_state_only": n_actions / elapsed,
    }


def _friction_or_none(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


PROBE_FLAGS: dict[str, tuple[type | object, str]] = {
    "bead_friction": (float, "override the beads' lateral friction"),
    "table_friction": (float, "override the table's lateral friction"),
    "lift_height": (float, "override the carry lift height in metres"),
    "settle_max_steps": (int, "override the settling cap in 240 Hz steps"),
    "bead_half_height": (
        float,
        "half-height of the beads' collision boxes in metres, <= 0.005 (flat beads tip less)",
    ),
    "solver_iterations": (int, "the world's constraint-solver iterations"),
    "constraint_max_force": (float, "newtons a bead-to-bead constraint may apply"),
    "relax_friction": (
        _friction_or_none,
        "bead-on-table friction while a stretched chain relaxes after settling, or 'none' for no relaxation",
    ),
}
"""``ChainPhysics`` fields this script can override, each a ``--field-name`` flag: its type, its help."""


def histogram(lengths: list[int]) -> str:
    counts = np.bincount(np.asarray(lengths), minlength=MAX_ACTIONS + 1)
    return "\n".join(f"    {n:2d} | {'#' * int(c)} {int(c)}" for n, c in enumerate(counts) if c)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", type=int, default=100, help="tasks per object (default 100)")
    parser.add_argument("--object", choices=["rope", "ring", "both"], default="both")
    parser.add_argument("--seed", type=int, default=0, help="first task seed")
    parser.add_argument(
        "--stability-actions",
        type=int,
        default=1000,
        help="random actions in the stability check (default 1000)",
    )
    parser.add_argument(
        "--stability-seeds",
        type=int,
        default=1,
        help="stability checks from seeds --seed, --seed + 1, ... (default 1): the worst "
        "stretch is one extreme of a chaotic run and varies between seeds",
    )
    for field, (kind, text) in PROBE_FLAGS.items():
        parser.add_argument(
            f"--{field.replace('_', '-')}",
            dest=field,
            type=kind,
            default=...,
            help=f"probe: {text} (default: the object's)",
        )
    args = parser.parse_args()
    if args.stability_seeds < 1:
        parser.error(f"--stability-seeds must be >= 1, got {args.stability_seeds}")
    # Probes of the per-object physics (docs/benchmarks.md section 1). The world is rebuilt from
    # gym_deformable.objects.PHYSICS on every reset, so overriding it here reaches every episode.
    overrides = {field: getattr(args, field) for field in PROBE_FLAGS if getattr(args, field) is not ...}
    if overrides:
        from gym_deformable.objects import PHYSICS

        for name, physics in PHYSICS.items():
            PHYSICS[name] = dataclasses.replace(physics, **overrides)
    objects = ["rope", "ring"] if args.object == "both" else [args.object]
    lines = [
        "## gym_deformable benchmark",
        "",
        f"`python scripts/benchmark_env.py {shlex.join(sys.argv[1:])}` on "
        f"{platform.processor() or platform.machine()}, one core per run, 128 px images, "
        "TinyRenderer.",
        "",
        "| object | tasks | oracle success (<=20) | mean / median / min / max actions | "
        "actions/s (step incl. arm + render) | reset s | end-to-end actions/s | "
        "render ms | missed picks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    hists = []
    for obj in objects:
        r = run_oracle(obj, args.tasks, args.seed)
        lens = np.asarray(r["lengths"])
        lines.append(
            f"| {obj} | {args.tasks} | {100 * r['success']:.1f} % | {lens.mean():.2f} / "
            f"{np.median(lens):.0f} / {lens.min()} / {lens.max()} | {r['actions_per_s']:.2f} | "
            f"{r['reset_s']:.2f} | {r['end_to_end_actions_per_s']:.2f} | "
            f"{r['render_ms']:.1f} | {r['missed_picks']} |"
        )
        frac = float(np.mean((lens >= 4) & (lens <= 19)))
        hists.append(
            f"Sequence lengths, {obj} ({100 * frac:.0f} % in 4-19):\n\n```\n{histogram(r['lengths'])}\n```"
        )
        print(f"[{obj}] done", flush=True)
    lines += (
        [""]
        + hists
        + [
            "",
            f"Stability, {args.stability_actions} random actions:",
            "",
            "| object | seed | max constraint stretch (mm) | bead z range (mm) | NaN | off table | "
            "actions/s (no rendering) |",
            "|---|---|---|---|---|---|---|",
        ]
    )
    for obj in objects:
        for seed in range(args.seed, args.seed + args.stability_seeds):
            s = stability(obj, args.stability_actions, seed)
            lines.append(
                f"| {obj} | {seed} | {1000 * s['stretch']:.2f} | {1000 * s['min_z']:.1f} .. "
                f"{1000 * s['max_z']:.1f} | {s['nan']} | {s['off_table']} | "
                f"{s['actions_per_s_state_only']:.2f} |"
            )
        print(f"[{obj}] stability done", flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
