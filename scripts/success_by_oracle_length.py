"""Success against the oracle's sequence length: are the held-out tasks a checkpoint fails the long ones?

lerobot-eval reports whether each held-out task was solved within 20 actions, not how long the task
is. The oracle (the paper's Algorithm 1, which made the demonstrations) is run here on each task
(``seed + i``, lerobot-eval's seeding; about 1-3 s a task) and its number of actions taken as the
task's length; each run's successes are then counted per length bin, and the mean length of the
tasks it solved and failed is printed. If success falls with the length within a goal shape too
(``--by-shape``), what fails is the sequence (errors compounding over the steps), not one shape's
geometry. ``--keep FILE`` keeps the lengths and shapes (keyed by this install's simulation
fingerprint) for the next call.

Each run is ``LABEL=PATH`` with the files ``graph-transporter compare`` reads (``evaluate``'s
summary.json or a lerobot-eval folder, which carries no seed, so ``--seed`` is used); commas pool
task sets. Example::

    E=outputs/reproduce_shipped/eval
    python scripts/success_by_oracle_length.py --keep outputs/oracle_lengths.json --by-shape \\
      baseline=$E/baseline_place_chain_pick_prior_chain_links_on_object \\
      graph=$E/graph_transporter_masks_pick_only_place_chain_pick_prior_chain_links_on_object
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from gym_deformable import MAX_EPISODE_STEPS
from gym_deformable.fingerprint import simulation_fingerprint
from gym_deformable.tasks import goal_shapes_for

from lerobot_graph_transporter.demonstrations.episodes import oracle_episode_at
from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED
from lerobot_graph_transporter.evaluation.compare import add_run_group_arguments, common_objects, load_group

Task = tuple[str, int, tuple[str, ...] | None]  # object, seed, goal shapes drawn from


def parse_bins(text: str) -> list[tuple[int, int]]:
    """``"1-3,4-6,7-20"`` -> [(1, 3), (4, 6), (7, 20)], checked to be increasing and disjoint."""
    bins = []
    for part in text.split(","):
        low, sep, high = part.partition("-")
        try:
            low_n, high_n = int(low), int(high if sep else low)
        except ValueError as err:
            raise ValueError(f"bad bin {part!r} in {text!r}: expected LOW-HIGH, e.g. 4-6") from err
        if low_n > high_n or (bins and low_n <= bins[-1][1]):
            raise ValueError(f"bins must be increasing and disjoint, got {text!r}")
        bins.append((low_n, high_n))
    return bins


def tasks_of(runs: list[dict], obj: str, default_seed: int) -> list[Task]:
    tasks = []
    for run in runs:
        seed = int(run.get("seed", default_seed))
        shapes = run[obj].get("goal_shapes")
        shapes = None if shapes is None else tuple(shapes)
        tasks += [(obj, seed + i, shapes) for i in range(len(run[obj]["episode_successes"]))]
    return tasks


def _key(task: Task) -> str:
    obj, seed, shapes = task
    return f"{obj}:{seed}:{','.join(shapes) if shapes else 'all'}"


def oracle_lengths(tasks: list[Task], keep: Path | None) -> tuple[dict[str, int | None], dict[str, str]]:
    """The oracle's length and the goal shape of each task (one env reset each), read from
    ``keep`` where this build kept them."""
    from tqdm.auto import tqdm

    here = simulation_fingerprint()
    lengths: dict = {}
    shapes: dict = {}
    if keep is not None and keep.is_file():
        record = json.loads(keep.read_text())
        if record.get("simulation_fingerprint") == here:
            lengths, shapes = record["lengths"], record.get("shapes", {})
    todo = [task for task in tasks if _key(task) not in lengths or _key(task) not in shapes]
    try:
        for task in tqdm(todo, desc="oracle episodes on the held-out tasks", disable=not todo):
            obj, seed, goal_shapes = task
            key = _key(task)
            lengths[key], shapes[key] = oracle_episode_at(obj, seed, goal_shapes, MAX_EPISODE_STEPS)
    finally:  # an interrupted run keeps what it measured
        if keep is not None and todo:
            keep.parent.mkdir(parents=True, exist_ok=True)
            record = {"simulation_fingerprint": here, "lengths": lengths, "shapes": shapes}
            keep.write_text(json.dumps(record) + "\n")
    return lengths, shapes


def _in_bin(n: int | None, low: int | None, high: int | None) -> bool:
    """``low`` None is the bin of tasks the oracle did not solve (``n`` None)."""
    return n is None if low is None else n is not None and low <= n <= high


def length_table(
    groups: dict[str, list[dict]],
    bins: list[tuple[int, int]],
    by_shape: bool,
    default_seed: int = EVAL_SEED,
    keep: Path | None = None,
) -> str:
    """Markdown: per object (and goal shape), each length bin's task count and each group's
    successes; then each group's mean oracle length over the tasks it solved and failed."""
    (first, first_runs), *others = groups.items()
    objects = common_objects([run for runs in groups.values() for run in runs])
    for label, runs in others:
        for obj in objects:
            if tasks_of(runs, obj, default_seed) != tasks_of(first_runs, obj, default_seed):
                raise ValueError(f"{label} ran on other {obj} tasks than {first} (seeds, counts or shapes)")
    tasks = {obj: tasks_of(first_runs, obj, default_seed) for obj in objects}
    lengths, shape_of = oracle_lengths([t for obj in objects for t in tasks[obj]], keep)
    solved = {
        label: {obj: [bool(s) for run in runs for s in run[obj]["episode_successes"]] for obj in objects}
        for label, runs in groups.items()
    }
    labelled = [(f"{low}-{high}" if low != high else str(low), low, high) for low, high in bins]
    labelled.append((f"oracle not within {MAX_EPISODE_STEPS}", None, None))
    shape_col = " goal shape |" if by_shape else ""
    lines = [
        f"| object |{shape_col} oracle actions | tasks | " + " | ".join(groups) + " |",
        "|---|" + ("---|" if by_shape else "") + "---|---|" + "---|" * len(groups),
    ]
    summary = []
    for obj in objects:
        n_of = [lengths[_key(t)] for t in tasks[obj]]
        shapes = [shape_of[_key(t)] if by_shape else None for t in tasks[obj]]
        for shape in (s for s in goal_shapes_for(obj == "ring") if s in shapes) if by_shape else [None]:
            for name, low, high in labelled:
                pick = [i for i, n in enumerate(n_of) if shapes[i] == shape and _in_bin(n, low, high)]
                if not pick:
                    continue
                cells = [
                    f"{sum(ok[obj][i] for i in pick)} ({sum(ok[obj][i] for i in pick) / len(pick):.0%})"
                    for ok in solved.values()
                ]
                head = f"| {obj} |" + (f" {shape} |" if by_shape else "")
                lines.append(f"{head} {name} | {len(pick)} | " + " | ".join(cells) + " |")
        for label, ok in solved.items():
            parts = []
            for outcome, name in ((True, "solved"), (False, "failed")):
                known = [n for n, s in zip(n_of, ok[obj], strict=True) if s == outcome and n is not None]
                if known:
                    parts.append(f"{name} {np.mean(known):.2f} ({len(known)})")
            summary.append(f"- {obj}, {label}: mean oracle actions of the tasks (count) " + ", ".join(parts))
    return "\n".join([*lines, "", *summary])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_group_arguments(parser)
    parser.add_argument(
        "--bins",
        default="0-2,3-4,5-6,7-9,10-20",
        help="oracle-length bins, LOW-HIGH joined by commas (default 0-2,3-4,5-6,7-9,10-20)",
    )
    parser.add_argument("--by-shape", action="store_true", help="the bins within each goal shape")
    parser.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="JSON file to keep the oracle's lengths in and read them back from",
    )
    args = parser.parse_args()
    try:
        bins = parse_bins(args.bins)
        groups = dict(load_group(text) for text in args.runs)
        print(length_table(groups, bins, args.by_shape, args.seed, args.keep))
    except ValueError as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
