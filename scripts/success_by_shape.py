"""Success per goal shape: which of the env's task families an evaluated checkpoint fails on.

``graph-transporter evaluate`` prints one run's success per goal shape; this sets several runs
(pooled task sets too, and files written before evaluate did) side by side. The tasks are drawn from
several goal shapes (rope: line, L, V, N, random; ring: circle, square, moved, random;
``gym_deformable.tasks``) that differ in difficulty. Task ``i`` of an evaluation is the env reset
with seed ``seed + i`` (lerobot-eval's seeding), so this resets the env at each of those seeds
(about 0.25 s each, no policy and no rendering needed beyond the env's own) to learn its goal
shape, then prints each run's successes per object and shape.

Each run is ``LABEL=PATH`` with the files ``graph-transporter compare`` reads (``evaluate``'s
summary.json or a lerobot-eval folder; a folder carries no seed, so ``--seed`` is used). Several
paths joined by commas are pooled: one row for two task sets of the same checkpoint. Example,
with ``E=docs/evaluations G=graph_transporter_se2_finetune_goal_mask_off_at_inference``::

    python scripts/success_by_shape.py \
    "se2=$E/${G}_2400_tasks_step_8000_plus_3000.json,$E/${G}_2400_tasks_step_8000_plus_3000_tasks_200000.json"
"""

from __future__ import annotations

import argparse
from collections import Counter

from lerobot_graph_transporter.demonstrations.episodes import goal_shape_at
from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED, success_by_shape
from lerobot_graph_transporter.evaluation.compare import add_run_group_arguments, common_objects, load_group
from lerobot_graph_transporter.evaluation.results import OBJECTS


def _shapes_of(run: dict, obj: str) -> tuple[str, ...] | None:
    shapes = run[obj].get("goal_shapes")
    return None if shapes is None else tuple(shapes)


def shape_counts(obj: str, runs: list[dict], default_seed: int) -> tuple[Counter, Counter]:
    """(solved, tasks) per shape, over the given runs of one group."""
    solved, tasks = Counter(), Counter()
    for run in runs:
        seed, successes = int(run.get("seed", default_seed)), run[obj]["episode_successes"]
        shapes = [goal_shape_at(obj, seed + i, _shapes_of(run, obj)) for i in range(len(successes))]
        for shape, part in success_by_shape(obj, successes, shapes).items():
            tasks[shape] += part["n_tasks"]
            solved[shape] += part["successes"]
    return solved, tasks


def _learn_shapes(runs: list[dict], default_seed: int) -> None:
    """Reset the env once per task up front, with a progress bar (about a minute per 200)."""
    from tqdm.auto import tqdm

    sets = task_sets(runs, default_seed)
    tasks = [(obj, seed + i, shapes) for obj, seed, n, shapes in sets for i in range(n)]
    for obj, seed, shapes in tqdm(tasks, desc="goal shapes (env resets)"):
        goal_shape_at(obj, seed, shapes)


def task_sets(runs: list[dict], default_seed: int) -> list[tuple[str, int, int, tuple[str, ...] | None]]:
    return sorted(
        (
            (obj, int(r.get("seed", default_seed)), len(r[obj]["episode_successes"]), _shapes_of(r, obj))
            for r in runs
            for obj in OBJECTS
            if obj in r  # evaluate --objects may have measured one object only
        ),
        key=lambda t: (t[0], t[1], t[2], t[3] or ()),
    )


def shape_table(groups: dict[str, list[dict]], default_seed: int = EVAL_SEED) -> str:
    """Markdown: per object and shape, the task count and each group's solved count and rate."""
    (first, first_runs), *others = groups.items()
    for label, runs in others:
        if task_sets(runs, default_seed) != task_sets(first_runs, default_seed):
            raise ValueError(
                f"{label} ran on other tasks than {first} (first seeds, counts or goal shapes differ): "
                "per-shape rates of different task sets are not comparable"
            )
    _learn_shapes(first_runs, default_seed)
    lines = [
        "| object | goal shape | tasks | " + " | ".join(groups) + " |",
        "|---|---|---|" + "---|" * len(groups),
    ]
    for obj in common_objects(first_runs):
        counts = {label: shape_counts(obj, runs, default_seed) for label, runs in groups.items()}
        tasks = counts[first][1]
        for shape in sorted(tasks):
            cells = [f"{solved[shape]} ({solved[shape] / tasks[shape]:.0%})" for solved, _ in counts.values()]
            lines.append(f"| {obj} | {shape} | {tasks[shape]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_group_arguments(parser)
    args = parser.parse_args()
    try:
        print(shape_table(dict(load_group(text) for text in args.runs), args.seed))
    except ValueError as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
