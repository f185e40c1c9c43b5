"""``graph-transporter compare``: evaluated checkpoints paired task by task on the same held-out
tasks (and frame by frame on their imitation errors), and the run loading the comparison scripts
(``scripts/pool_seeds.py``, ``success_by_shape.py``, ``success_by_oracle_length.py``) share."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def load_run(label: str, path: Path) -> dict:
    """Per-object successes of one evaluated checkpoint: an ``evaluate`` summary.json, or a folder
    holding lerobot-eval's ``rope/`` and ``ring/`` outputs (``evaluate``'s or ``reproduce``'s
    ``eval/<model>``)."""
    from lerobot_graph_transporter.evaluation.checkpoint import recorded_fingerprint, recorded_goal_shapes
    from lerobot_graph_transporter.evaluation.lerobot_runs import summarize_eval
    from lerobot_graph_transporter.evaluation.results import OBJECTS

    if path.is_dir():
        infos = {obj: path / obj / "eval_info.json" for obj in OBJECTS}
        infos = {obj: info for obj, info in infos.items() if info.is_file()}
        if not infos:
            wanted = " or ".join(str(path / obj / "eval_info.json") for obj in OBJECTS)
            raise ValueError(f"{label}: {path} is not a lerobot-eval folder (no {wanted})")
        runs = {obj: summarize_eval(json.loads(p.read_text())) for obj, p in infos.items()}
        for obj, info in infos.items():
            if (fingerprint := recorded_fingerprint(info.parent)) is not None:
                runs[obj]["simulation_fingerprint"] = fingerprint
            runs[obj]["goal_shapes"] = recorded_goal_shapes(info.parent)
            runs[obj]["eval_dir"] = str(info.parent)  # where compare --by-shape keeps the tasks' shapes
        # reproduce's eval/<row> has its errors in imitation/<row>.json
        cache = path.parent.parent / "imitation" / f"{path.name}.json"
        runs["imitation_cache"] = str(cache) if cache.is_file() else None
        return runs
    if not path.is_file():
        raise ValueError(f"{label}: no such file or folder {path}")
    try:
        summary = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{label}: {path} is not JSON ({e}); give evaluate's summary.json") from e
    if not isinstance(summary, dict):
        raise ValueError(f"{label}: {path} is not a summary.json (not a JSON object)")
    # evaluate records its objects; older files hold both, or one (the chain controller's rope)
    objects = summary.get("objects") or [obj for obj in OBJECTS if obj in summary] or list(OBJECTS)
    for obj in objects:
        if "episode_successes" not in summary.get(obj, {}):
            raise ValueError(f"{label}: {path} has no per-task successes for {obj} (not a summary.json?)")
    if summary.get("imitation_cache"):
        summary["imitation_cache"] = str(path.parent / summary["imitation_cache"])
    return summary


def common_objects(runs: list[dict]) -> list[str]:
    """The objects every run measured (``evaluate --objects`` may leave one out), in OBJECTS' order."""
    from lerobot_graph_transporter.evaluation.results import OBJECTS

    objects = [obj for obj in OBJECTS if all(obj in run for run in runs)]
    if not objects:
        raise ValueError("the runs have no object in common (evaluate --objects): nothing to pair")
    left_out = [obj for obj in OBJECTS if obj not in objects and any(obj in run for run in runs)]
    if left_out:
        print(f"note: {', '.join(left_out)} left out: not measured by every run", file=sys.stderr)
    return objects


def load_group(text: str) -> tuple[str, list[dict]]:
    """``LABEL=PATH[,PATH...]`` -> (label, one ``load_run`` per path): runs pooled as one group."""
    label, sep, paths = text.partition("=")
    if not sep or not label or not paths:
        raise ValueError(f"expected LABEL=PATH[,PATH...], got {text!r}")
    return label, [load_run(label, Path(p)) for p in paths.split(",")]


def run_compare(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.evaluation.metrics import paired_success

    runs: dict[str, dict] = {}
    for run in args.runs:
        label, sep, path = run.partition("=")
        if not sep or not label:
            raise ValueError(f"expected LABEL=PATH, got {run!r}")
        if label in runs:
            raise ValueError(f"label {label!r} given twice: each run needs its own")
        runs[label] = load_run(label, Path(path))
    if len(runs) < 2:
        raise ValueError("compare needs at least two LABEL=PATH runs")
    (ref_label, ref), *others = runs.items()
    objects = common_objects(list(runs.values()))
    for label, other in others:
        # Older summaries lack the seed; evaluate's default then. The eval batch size is no reason
        # to refuse: lerobot-eval seeds episode k with seed + k whatever the batch, and the same
        # episodes came out frame for frame at batch 1 and 4 (docs/design.md, "Comparing two models").
        if "seed" in ref and "seed" in other and ref["seed"] != other["seed"]:
            raise ValueError(
                f"{label} and {ref_label} ran on different tasks (seed {other['seed']} vs {ref['seed']})"
            )
        for obj in objects:  # evaluate --goal-shapes draws other tasks from the same seeds
            theirs, ours = other[obj].get("goal_shapes"), ref[obj].get("goal_shapes")
            if theirs != ours:
                raise ValueError(
                    f"{label} and {ref_label} ran on different {obj} tasks (goal shapes {theirs or 'all'} "
                    f"vs {ours or 'all'}, evaluate --goal-shapes)"
                )
    # Episodes made by different simulations (another pybullet or numpy build, or other physics) are
    # not the same episodes, so task-by-task pairs mean less; said, not refused, as the tasks' seeds
    # are the same. The digest is the rope's: the rope's physics changed alone in the 28th session.
    different = [
        f"{label} on {obj}"
        for label, other in others
        for obj in objects
        if None not in (ref[obj].get("simulation_fingerprint"), other[obj].get("simulation_fingerprint"))
        and ref[obj]["simulation_fingerprint"] != other[obj]["simulation_fingerprint"]
    ]
    if different:
        print(
            f"warning: {', '.join(different)} ran on another simulation build than {ref_label} "
            "(simulation_fingerprint differs: another pybullet or numpy build, or the earlier rope "
            "physics): the same seeds likely gave different episodes, so the pairs below compare two draws "
            "per task, not one episode (docs/design.md, 'Reproducible across installs'; the digest "
            "is the rope's, so ring pairs across the rope's physics change are one episode still)",
            file=sys.stderr,
        )
    lines = [
        f"Paired against {ref_label} (same held-out tasks; p: two-sided exact McNemar test)",
        "",
        "| object | run | success | solved only by it | solved only by the reference | p |",
        "|---|---|---|---|---|---|",
    ]
    for obj in objects:
        base = ref[obj]["episode_successes"]
        lines.append(f"| {obj} | {ref_label} (reference) | {sum(base)} / {len(base)} | | | |")
        for label, other in others:
            try:
                pair = paired_success(other[obj]["episode_successes"], base)
            except ValueError as err:
                raise ValueError(f"{label} vs {ref_label} on {obj}: {err}") from err
            lines.append(_pair_row([obj, label], pair))
    lines += _paired_imitation(ref_label, ref, others, objects)
    if args.by_shape:
        lines += ["", *_paired_by_shape(ref_label, ref, others, objects)]
    print("\n".join(lines))
    return 0


def _imitation_frames(run: dict, objects: list[str]) -> tuple[dict | None, str | None]:
    """A run's per-frame imitation errors of ``objects`` (those of its goal shapes where it was
    evaluated on some), and the digest of the dataset they were measured on; (None, None) without."""
    from lerobot_graph_transporter.evaluation.checkpoint import recorded_dataset, recorded_frames

    cache = run.get("imitation_cache")
    frames = recorded_frames(Path(cache)) if cache else None
    if frames is None:
        return None, None
    digest = (recorded_dataset(Path(cache)) or {}).get("digest")
    mine = {}
    for obj in (o for o in objects if o in frames):
        shapes = run[obj].get("goal_shapes")
        keep = [i for i, s in enumerate(frames[obj]["shape"]) if shapes is None or s in shapes]
        mine[obj] = {field: [values[i] for i in keep] for field, values in frames[obj].items()}
    return mine, digest


PAIRED_ERROR_HEADER = (
    "| object | error | run | reference | difference (95 % CI) | p | frames / episodes |",
    "|---|---|---|---|---|---|---|",
)


def paired_error_row(obj: str, error: str, run: str, reference: str, test: dict) -> str:
    """One ``PAIRED_ERROR_HEADER`` row: ``metrics.paired_error_difference``'s figures for ``run``."""
    interval = f"{test['difference']:+.4f} ({test['ci95_low']:+.4f} to {test['ci95_high']:+.4f})"
    return (
        f"| {obj} | {error} | {run} {test['mean_a']:.4f} | {reference} {test['mean_b']:.4f} | "
        f"{interval} | {test['p_value']:.3f} | {test['n_frames']} / {test['n_groups']} |"
    )


def _paired_imitation(
    ref_label: str, ref: dict, others: list[tuple[str, dict]], objects: list[str]
) -> list[str]:
    """compare's second table: each run's imitation errors minus the reference's on the same frames
    (``metrics.paired_errors``), from the per-frame errors kept beside their imitation caches; a run
    without them, or measured on another dataset or split, is named in a note instead."""
    from lerobot_graph_transporter.evaluation.metrics import paired_errors

    ref_frames, ref_digest = _imitation_frames(ref, objects)
    mine = {label: _imitation_frames(other, objects) for label, other in others}
    if ref_frames is None and all(frames is None for frames, _ in mine.values()):
        return []  # evaluated before the frames were kept, or success only: the success table alone
    rows, notes = [], []
    for label, (frames, digest) in mine.items():
        if ref_frames is None or frames is None:
            which = ref_label if ref_frames is None else label
            notes.append(
                f"{label}: no imitation errors paired, {which} has no per-frame errors kept "
                "(success only, or measured before they were kept: "
                "scripts/compare_imitation.py measures them)"
            )
            continue
        if None not in (digest, ref_digest) and digest != ref_digest:
            notes.append(f"{label}: no imitation errors paired, measured on another dataset than {ref_label}")
            continue
        try:
            tests = paired_errors(frames, ref_frames)
        except ValueError as err:  # another split of the same dataset
            notes.append(f"{label}: no imitation errors paired, {err}")
            continue
        rows += [
            paired_error_row(obj, error, label, ref_label, test)
            for obj, by_error in tests.items()
            for error, test in by_error.items()
        ]
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    if not rows:
        return []
    return [
        "",
        f"Imitation error paired against {ref_label} (the same frames; difference: run minus reference, "
        "negative: the run is closer to the oracle; 95 % interval and two-sided sign-flip p over episodes)",
        "",
        *PAIRED_ERROR_HEADER,
        *rows,
    ]


def _pair_row(cells: list[str], pair: dict) -> str:
    """One row of compare's tables: the leading ``cells``, then ``paired_success``'s figures."""
    figures = [
        f"{pair['a_successes']} / {pair['n_tasks']}",
        pair["only_a"],
        pair["only_b"],
        f"{pair['p_value']:.3f}",
    ]
    return "| " + " | ".join(str(c) for c in [*cells, *figures]) + " |"


def _paired_by_shape(
    ref_label: str, ref: dict, others: list[tuple[str, dict]], objects: list[str]
) -> list[str]:
    """compare's table again within each goal shape: which task families a difference comes from.

    The runs met the same tasks (checked before), so each task's shape is drawn once from the env at
    its seed (``seed + i``, lerobot-eval's seeding; a folder's seed is evaluate's default). When a run
    is a lerobot-eval folder the shapes are kept beside it (``checkpoint.episode_shapes``) and read
    back next time; summary.json runs have no folder, so theirs are drawn each time."""
    from gym_deformable.tasks import goal_shapes_for
    from tqdm.auto import tqdm

    from lerobot_graph_transporter.demonstrations.episodes import goal_shape_at
    from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED, episode_shapes
    from lerobot_graph_transporter.evaluation.metrics import paired_success

    seed = ref.get("seed", EVAL_SEED)
    lines = [
        "Paired per goal shape (each task's shape drawn from the env at its seed)",
        "",
        "| object | goal shape | run | success | solved only by it | solved only by the reference | p |",
        "|---|---|---|---|---|---|---|",
    ]
    for obj in objects:
        base = ref[obj]["episode_successes"]
        asked = None if ref[obj].get("goal_shapes") is None else tuple(ref[obj]["goal_shapes"])
        runs = (ref, *(other for _, other in others))
        folder = next((run[obj]["eval_dir"] for run in runs if "eval_dir" in run[obj]), None)
        if folder is not None:
            shapes = episode_shapes(obj, Path(folder), len(base), seed, asked)
        else:
            shapes = [
                goal_shape_at(obj, seed + i, asked)
                for i in tqdm(
                    range(len(base)), desc=f"{obj}: goal shapes of the tasks (env resets)", leave=False
                )
            ]
        for shape in (s for s in goal_shapes_for(obj == "ring") if s in shapes):
            pick = [i for i, s in enumerate(shapes) if s == shape]
            mine = [base[i] for i in pick]
            lines.append(f"| {obj} | {shape} | {ref_label} (reference) | {sum(mine)} / {len(mine)} | | | |")
            for label, other in others:
                pair = paired_success([other[obj]["episode_successes"][i] for i in pick], mine)
                lines.append(_pair_row([obj, shape, label], pair))
    return lines


def add_run_group_arguments(
    parser: argparse.ArgumentParser, seed: bool = True, first_is_reference: bool = False
) -> None:
    """The comparison scripts' ``LABEL=PATH[,PATH...]`` positional arguments (``args.runs``, each
    read by ``load_group``), and with ``seed`` the first task's seed of files that record none."""
    from lerobot_graph_transporter.evaluation.protocol import EVAL_SEED

    text = "evaluate's summary.json or a lerobot-eval folder; commas pool task sets"
    text += "; the first is the reference" if first_is_reference else ""
    parser.add_argument("runs", nargs="+", metavar="LABEL=PATH[,PATH...]", help=text)
    if seed:
        parser.add_argument(
            "--seed",
            type=int,
            default=EVAL_SEED,
            help=f"first task's seed for files that do not record one (default {EVAL_SEED})",
        )


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="paired comparison of evaluated checkpoints on the same held-out tasks",
        description=(
            "Reads each run's per-task successes (the summary.json that evaluate writes, or a folder with "
            "lerobot-eval's rope/ and ring/ outputs, such as reproduce's eval/<model>) and prints, per "
            "object, each run against the first: the tasks only one of the two solved, and the exact "
            "McNemar p-value of that split (small: unlikely to be chance), over the objects every run "
            "measured. The runs must have met the same held-out tasks (evaluate's and reproduce's "
            "defaults do). Where both runs' per-frame imitation errors are kept beside their imitation "
            "caches (evaluate and reproduce keep them) and come from the same dataset and split, it "
            "also pairs those frame by frame: run minus reference, a 95 % interval and a sign-flip "
            "p-value over episodes. Example: graph-transporter "
            "compare graph=outputs/a/summary.json baseline=outputs/reproduce/eval/baseline"
        ),
    )
    p.add_argument("runs", nargs="+", metavar="LABEL=PATH", help="the first is the reference")
    p.add_argument(
        "--by-shape",
        action="store_true",
        help="also pair the runs within each goal shape (each task's shape drawn from the env at its "
        "seed, about 0.3 s a task): which task families a difference comes from",
    )
    p.set_defaults(handler=run_compare)
