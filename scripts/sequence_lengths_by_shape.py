"""The oracle's sequence lengths of a generated dataset, per goal shape and crumpling count.

``graph-transporter generate`` writes one length table per object (``sequence_lengths.md``); the
paper's dataset runs mostly 4 to 19 actions. Which task families make a dataset short or long is
what a change of the task sampler (``gym_deformable.tasks``) or of the physics would have to move,
so this resets the env at each episode's recorded seed (state only, no rendering; well under a
second each) to learn its goal shape and its number of crumpling moves, and prints the lengths
per object and shape, then per object and crumpling count.

Example: ``python scripts/sequence_lengths_by_shape.py outputs/datasets/graph_transporter_demos``
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from lerobot_graph_transporter.demonstrations.generate import load_sidecar
from lerobot_graph_transporter.demonstrations.plan import GenerationPlan

IN_PAPER_RANGE = (4, 19)
"""The paper's "mostly 4 to 19 actions" (its Fig. 5)."""


def task_plans(episodes: list[dict], plans: list[GenerationPlan]) -> list[tuple[str, int]]:
    """(goal shape, crumpling moves) of each episode, from an env reset at its seed, the env drawing
    from its plan's goal shapes (a merged dataset's episode: its source's plan)."""
    from gym_deformable.env import DeformableEnv
    from tqdm.auto import tqdm

    envs: dict[tuple[str, tuple[str, ...] | None], DeformableEnv] = {}
    out = []
    try:
        for episode in tqdm(episodes, desc="task plans (env resets)"):
            obj = episode["object"]
            shapes = plans[episode.get("source", 0)].shapes_for(obj)
            if (obj, shapes) not in envs:
                envs[obj, shapes] = DeformableEnv(obj, render_mode=None, obs_type="state", goal_shapes=shapes)
            env = envs[obj, shapes]
            env.reset(seed=int(episode["seed"]))
            out.append((env.task_plan.shape, int(env.task_plan.n_perturbations)))
    finally:
        for env in envs.values():
            env.close()
    return out


def length_rows(lengths: dict[tuple[str, str], list[int]]) -> list[str]:
    lo, hi = IN_PAPER_RANGE
    rows = []
    for (obj, group), values in sorted(lengths.items()):
        a = np.asarray(values)
        share = float(((a >= lo) & (a <= hi)).mean())
        rows.append(f"| {obj} | {group} | {len(a)} | {a.mean():.2f} | {np.median(a):g} | {share:.0%} |")
    return rows


def tables(root: Path, split: str | None = None) -> str:
    sidecar = load_sidecar(root)
    plans = [GenerationPlan.from_json(source["plan"]) for source in sidecar.get("sources", [sidecar])]
    episodes = [e for e in sidecar["episodes"] if split is None or e["split"] == split]
    if not episodes:
        raise ValueError(f"{root} has no episodes" + (f" in split {split!r}" if split else ""))
    by_shape: dict[tuple[str, str], list[int]] = defaultdict(list)
    by_count: dict[tuple[str, str], list[int]] = defaultdict(list)
    for episode, (shape, count) in zip(episodes, task_plans(episodes, plans), strict=True):
        by_shape[episode["object"], shape].append(int(episode["n_actions"]))
        by_count[episode["object"], f"{count:02d}"].append(int(episode["n_actions"]))
    lo, hi = IN_PAPER_RANGE
    head = f"| object | {{}} | episodes | mean actions | median | in {lo}..{hi} |\n|---|---|---|---|---|---|"
    return "\n".join(
        [
            head.format("goal shape"),
            *length_rows(by_shape),
            "",
            head.format("crumpling moves"),
            *length_rows(by_count),
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("root", type=Path, help="dataset folder written by `graph-transporter generate`")
    parser.add_argument("--split", choices=["train", "val", "test"], default=None, help="one split only")
    args = parser.parse_args()
    try:
        print(tables(args.root, args.split))
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
