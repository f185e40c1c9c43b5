"""Sub-commands ``imitation``, ``evaluate``, ``reproduce`` and ``demo`` of ``graph-transporter``
(``compare`` is in ``compare.py``)."""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import ExitStack
from dataclasses import asdict
from pathlib import Path

from lerobot_graph_transporter.argument_types import (
    check_device,
    device_name,
    output_file,
    output_folder,
    positive_int,
)
from lerobot_graph_transporter.atomic_files import write_text_atomically
from lerobot_graph_transporter.evaluation.results import NOTES_FILE, cell
from lerobot_graph_transporter.folder_lock import hold_folder
from lerobot_graph_transporter.inference_overrides import InferenceOverrides, add_inference_arguments

DEFAULT_OUTPUT = {"demo": Path("outputs/demo"), "paper": Path("outputs/reproduce")}


def _cmd_imitation(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.evaluation.imitation import evaluate_imitation

    check_device(args.device)
    errors = evaluate_imitation(
        args.policy_path,
        args.dataset_root,
        args.dataset_repo_id,
        args.split,
        args.batch_size,
        args.device,
        overrides=InferenceOverrides.from_args(args),
    )
    print(f"| object | goal shape | e_pick | e_place | frames ({args.split}) |\n|---|---|---|---|---|")
    for obj, e in errors.items():
        for shape, part in [("all", e), *e["by_shape"].items()]:
            print(f"| {obj} | {shape} | {part['e_pick']:.3f} | {part['e_place']:.3f} | {part['n_frames']} |")
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomically(args.output, json.dumps(errors, indent=2))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    check_device(args.device)
    with ExitStack() as held:  # the measurement's lock, once its files' names are known
        return _evaluate(args, held)


def _evaluate(args: argparse.Namespace, held: ExitStack) -> int:
    from lerobot_graph_transporter.demonstrations.plan import goal_shapes_by_object, goal_shapes_spelling
    from lerobot_graph_transporter.evaluation import lerobot_runs
    from lerobot_graph_transporter.evaluation.checkpoint import (
        ENV_TASKS,
        add_success_by_shape,
        eval_done,
        held_out_success,
        imitation_errors,
    )
    from lerobot_graph_transporter.evaluation.metrics import wilson_interval
    from lerobot_graph_transporter.hub import check_local_checkpoint

    # Before any child lerobot-eval, whose draccus traceback would say less (--no-imitation loads
    # nothing here first).
    check_local_checkpoint(args.policy_path)
    # Another inference setting is another measurement: its own cache files, never the checkpoint's.
    overrides = InferenceOverrides.from_args(args)
    suffix = overrides.suffix()
    # The held-out tasks are rendered as the model's data were (the same tasks either way); the
    # test frames of the other kind of images are another measurement: their own cache too.
    bead_colors = _bead_colors(args.bead_colors, args.dataset_root, args.policy_path)
    beads_suffix = "" if bead_colors == "uniform" else f"_{bead_colors}_beads"
    imitation_cache = args.output_dir / f"imitation_{args.split}{suffix}{beads_suffix}.json"
    objects = tuple(dict.fromkeys(args.objects))
    # Tasks drawn from some goal shapes only are other tasks: their own folders; the imitation
    # error is then that of the split's frames of those shapes (measured per shape, one cache).
    shapes = None if args.goal_shapes is None else goal_shapes_by_object(args.goal_shapes, objects)
    eval_suffix = suffix
    if shapes is not None:
        eval_suffix += "_goal_shapes_" + "_".join(goal_shapes_spelling(shapes))
    eval_suffix += beads_suffix
    # The same measurement started twice into one folder (a resume typed while it runs) would run
    # the same lerobot-eval folders at once: the second stops. Other settings go on side by side.
    summary = args.output_dir / f"summary{eval_suffix}.json"
    held.enter_context(
        hold_folder(
            args.output_dir, f"evaluate of {summary.name}", f".graph_transporter_evaluate{eval_suffix}.lock"
        )
    )
    if args.no_imitation and not imitation_cache.exists():  # success alone
        errors: dict = {}
    elif not args.no_imitation and args.dataset_root is None:
        raise ValueError("--dataset.root is required for the imitation error (--no-imitation: success only)")
    else:  # measured, or read from the folder's cache (which needs no dataset)
        errors = imitation_errors(
            args.policy_path,
            args.dataset_root,
            args.dataset_repo_id,
            imitation_cache,
            split=args.split,
            device=args.device,
            overrides=overrides,
            threads=args.threads,
            per_shape=shapes is not None,
        )
        if shapes is not None:  # an object's by_shape holds its own shapes only: others add no frame
            from lerobot_graph_transporter.evaluation.imitation import errors_of_shapes

            parts = {obj: errors_of_shapes(e, tuple(args.goal_shapes)) for obj, e in errors.items()}
            errors = {obj: part for obj, part in parts.items() if part is not None}
    # The objects' lerobot-eval runs, --jobs at a time (in turn with --jobs 1).
    eval_dir = args.output_dir / f"eval{eval_suffix}"  # one folder per object in it
    outs = {obj: eval_dir / obj for obj in objects}
    runs = {
        obj: lerobot_runs.thread_capped(
            held_out_success,
            checkpoint=args.policy_path,
            obj=obj,
            out=out,
            eval_episodes=args.eval_episodes,
            seed=args.seed,
            eval_batch_size=args.eval_batch_size,
            device=args.device,
            overrides=overrides,
            label=obj,  # one checkpoint here: the object tells the two runs' echoed lines apart
            goal_shapes=None if shapes is None else shapes[obj],
            bead_colors=bead_colors,
        )
        for obj, out in outs.items()
    }
    pending = [obj for obj, out in outs.items() if not eval_done(out)]
    successes = lerobot_runs.side_by_side(runs, args.jobs, pending, "lerobot-eval", threads=args.threads)
    # An object measured in this folder by an earlier run (same setting, same number of tasks)
    # stays in summary.json: ``--objects rope`` then ``--objects ring`` sums up both, as one run would.
    for obj in (o for o in ENV_TASKS if o not in objects):
        out = eval_dir / obj
        if not eval_done(out):
            continue
        try:
            theirs = None if shapes is None else goal_shapes_by_object(args.goal_shapes, (obj,))[obj]
            successes[obj] = held_out_success(
                args.policy_path,
                obj,
                out,
                args.eval_episodes,
                seed=args.seed,
                progress=False,
                overrides=overrides,
                goal_shapes=theirs,
                bead_colors=bead_colors,
            )
        except ValueError as err:  # another --eval-episodes: not the same measurement
            print(f"{obj}: the earlier run in {out} is left out of the summary ({err})", file=sys.stderr)
            continue
        objects += (obj,)
        print(f"{obj}: kept from an earlier run in {out}", flush=True)
    # Which goal shapes fail: each task's shape, drawn here in turn (no lerobot-eval in flight).
    for obj in objects:
        successes[obj] = add_success_by_shape(obj, eval_dir / obj, successes[obj], seed=args.seed)
    # A dataset without one of the objects (generate --objects) leaves its errors n/a.
    measured = {obj: {**errors.get(obj, {}), **successes[obj]} for obj in objects}
    lines = [
        "| object | e_pick | e_place | success | 95 % CI | tasks | mean actions (successful) |",
        "|---|---|---|---|---|---|---|",
    ]
    for obj, m in measured.items():
        lo, hi = wilson_interval(m["successes"], m["n_tasks"])
        actions = m["mean_actions_successful"]
        lines.append(
            f"| {obj} | {cell(m.get('e_pick'))} | {cell(m.get('e_place'))} | "
            f"{cell(m['success_rate'], pct=True)} | "
            f"{100 * lo:.0f}-{100 * hi:.0f} % | {m['n_tasks']} | "
            + (f"{actions:.1f} |" if actions is not None else "n/a |")
        )
    lines += ["", "| object | goal shape | solved / tasks | success | 95 % CI |", "|---|---|---|---|---|"]
    for obj, m in measured.items():
        for shape, part in m["success_by_shape"].items():
            lo, hi = wilson_interval(part["successes"], part["n_tasks"])
            lines.append(
                f"| {obj} | {shape} | {part['successes']} / {part['n_tasks']} | "
                f"{cell(part['success_rate'], pct=True)} | {100 * lo:.0f}-{100 * hi:.0f} % |"
            )
    print("\n".join(lines))
    write_text_atomically(  # compare may read it while it is written
        summary,
        json.dumps(
            {
                "policy_path": str(args.policy_path),
                "seed": args.seed,
                "eval_batch_size": args.eval_batch_size,
                **asdict(overrides),
                "threads": args.threads,
                "jobs": args.jobs,
                "goal_shapes": None if shapes is None else {obj: list(v) for obj, v in shapes.items()},
                "bead_colors": bead_colors,
                "objects": list(objects),
                # beside this file: the errors and, where kept, every frame's (compare pairs them)
                "imitation_cache": imitation_cache.name if imitation_cache.exists() else None,
                **measured,
            },
            indent=2,
        ),
    )
    print(f"written to {summary}")
    return 0


def _bead_colors(asked: str | None, dataset_root: Path | None, policy_path: Path | None = None) -> str:
    """``evaluate``'s rendering: the one asked for, else the dataset's; asking for another than the
    dataset's is an error (its imitation error would be measured on other images than the tasks').
    Without a dataset, the one the checkpoint was trained on where it is still there (its
    ``train_config.json``), so that a model of marked beads is not run on one colour unasked."""
    from lerobot_graph_transporter.demonstrations.generate import SIDECAR, dataset_bead_colors

    theirs = None
    if dataset_root is not None and (Path(dataset_root) / SIDECAR).is_file():
        theirs = dataset_bead_colors(dataset_root)
    if asked is not None and theirs is not None and asked != theirs:
        raise ValueError(
            f"--bead-colors {asked}, but {dataset_root}'s images have bead_colors={theirs}: evaluate a "
            "model on the kind of images it was trained on (leave --bead-colors out to follow the dataset)"
        )
    if asked is None and theirs is None and policy_path is not None:
        from lerobot_graph_transporter.evaluation.imitation import training_data

        trained_on = (training_data(policy_path) or (None,))[0]
        if trained_on is not None and (trained_on / SIDECAR).is_file():
            theirs = dataset_bead_colors(trained_on)
            print(
                f"bead_colors={theirs}, as the images of {trained_on}, the checkpoint's training data "
                "(--bead-colors to choose)",
                flush=True,
            )
    return asked or theirs or "uniform"


def _reproduce(args: argparse.Namespace, preset_name: str) -> int:
    from lerobot_graph_transporter.evaluation.reproduce import preset_with_overrides, reproduce

    overrides = {field: getattr(args, field, None) for field, _ in PRESET_FLAGS.values()}
    preset = preset_with_overrides(preset_name, **overrides)
    output_dir = args.output_dir or DEFAULT_OUTPUT[preset_name]
    results_dir = args.results_dir or (Path("docs") if preset_name == "paper" else output_dir)
    if getattr(args, "notes_only", False):
        return _rewrite_notes(results_dir)
    check_device(args.device)
    models = ("graph_transporter", "baseline")
    if args.with_ground_truth_keypoints:
        models += ("ground_truth_keypoints",)
    reproduce(
        output_dir,
        preset,
        preset_name,
        results_dir,
        device=args.device,
        models=models,
        inference_mask_rows=tuple(dict.fromkeys(args.inference_masks_rows)),
        test_time_augmentation_rows=tuple(dict.fromkeys(args.test_time_augmentation_rows)),
        rows=tuple(args.rows),
        train_options=getattr(args, "train_options", {}),
    )
    print(f"results written to {results_dir / 'results.md'} and {results_dir / 'results.json'}")
    return 0


def _rewrite_notes(results_dir: Path) -> int:
    from lerobot_graph_transporter.evaluation.results import read_notes, replace_notes

    md_path, notes_path = results_dir / "results.md", results_dir / NOTES_FILE
    if not md_path.is_file():
        raise FileNotFoundError(f"{md_path} does not exist: run `graph-transporter reproduce` first")
    notes = read_notes(results_dir)
    if notes is None:
        raise FileNotFoundError(f"{notes_path} does not exist: write the notes there first")
    write_text_atomically(md_path, replace_notes(md_path.read_text(), notes))
    print(f"{md_path}: Notes section replaced by {notes_path}")
    return 0


# Pipeline flags whose default comes from the preset: flag -> (Preset field, help). Unset flags
# stay off the namespace (argparse.SUPPRESS), so --help shows the presets' values, not "None".
PRESET_FLAGS = {
    "--tasks-per-object": ("tasks_per_object", "demonstration tasks per object"),
    "--steps": ("steps", "training steps per model"),
    "--batch-size": ("batch_size", "training batch size"),
    "--eval-episodes": ("eval_episodes", "held-out tasks per object"),
    "--detector-steps": ("detector_steps", "keypoint detector pretraining steps"),
    "--workers": ("workers", "simulation processes for generation"),
    "--train-jobs": (
        "train_jobs",
        "models trained at once, the CPU cores shared out evenly (1: one after the other with all cores)",
    ),
    "--eval-jobs": (
        "eval_jobs",
        "lerobot-eval runs at once (one object of one results row each), the CPU cores shared out evenly "
        "(1: one after the other with all cores)",
    ),
}


def _add_pipeline_args(p: argparse.ArgumentParser) -> None:
    from lerobot_graph_transporter.evaluation.protocol import PRESETS

    defaults = ", ".join(f"{name} {folder}" for name, folder in sorted(DEFAULT_OUTPUT.items()))
    p.add_argument(
        "--output-dir",
        type=output_folder,
        default=None,
        help=f"where data, checkpoints and logs go (default: the preset's; {defaults})",
    )
    p.add_argument(
        "--results-dir",
        type=output_folder,
        default=None,
        help="where results.md/json and figures go (default: docs for the paper preset, the output "
        "folder for the demo)",
    )
    for flag, (field, text) in PRESET_FLAGS.items():
        values = ", ".join(f"{name} {getattr(preset, field)}" for name, preset in PRESETS.items())
        help_text = f"{text} (default: the preset's; {values})"
        p.add_argument(flag, type=int, default=argparse.SUPPRESS, help=help_text)
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:N, mps or xpu")
    p.add_argument(
        "--with-ground-truth-keypoints",
        action="store_true",
        help="also train and evaluate the model on the simulator's bead positions (a diagnostic "
        "upper bound for the keypoint detector; not in the paper)",
    )
    from lerobot_graph_transporter.evaluation.results import INFERENCE_MASK_ROWS, TEST_TIME_AUGMENTATION_ROWS

    p.add_argument(
        "--inference-masks-rows",
        nargs="*",
        default=["pick_only"],
        choices=sorted(INFERENCE_MASK_ROWS),
        metavar="SETTING",
        help="also evaluate the trained Graph-Transporter acting with these --policy.inference_masks "
        "settings, each its own results row (no retraining): pick_only leaves the goal mask out, none "
        "both masks (docs/benchmarks.md section 3); the flag with no setting adds no such row",
    )
    p.add_argument(
        "--test-time-augmentation-rows",
        nargs="*",
        default=[],
        choices=sorted(TEST_TIME_AUGMENTATION_ROWS),
        metavar="SETTING",
        help="also evaluate every row above with these --policy.test_time_augmentation settings, each "
        "its own row (no retraining; about 2.5x the evaluation time per row for dihedral): dihedral "
        "averages the maps over 8 turns and mirror images, rotations over 4 turns (default: no such row)",
    )
    p.add_argument(
        "--train-options",
        default=argparse.SUPPRESS,  # its own "(default: none ...)" below, not "(default: {})"
        type=_train_options,
        metavar="SETTINGS",
        help="train every model (Graph-Transporter and baseline alike) with these GraphTransporterConfig "
        "fields beyond the paper: name=value pairs joined by commas, passed to lerobot-train as "
        "--policy.NAME=VALUE, e.g. se2_augmentation=true (the best recipe measured, docs/benchmarks.md "
        "section 3); results.md names them. An output folder keeps the options its models were trained "
        "with and refuses others (default: none, the paper's training)",
    )
    p.add_argument(
        "--rows",
        nargs="*",
        default=[],
        type=_override_row,
        metavar="MODEL:SETTINGS",
        help="also evaluate a trained model (graph_transporter, baseline, or ground_truth_keypoints with "
        "--with-ground-truth-keypoints) acting with other inference settings, each its own row after "
        "the others (no retraining; --test-time-augmentation-rows does not multiply these, give "
        "test_time_augmentation=... in the row instead). SETTINGS: name=value pairs joined by commas, "
        "the names of the --policy.* flags of `graph-transporter evaluate`, e.g. "
        "graph_transporter:inference_masks=pick_only,place_source=chain,pick_prior=chain,chain_links=on_object"
        " (default: no such row)",
    )


def _train_options(text: str) -> dict:
    """``name=value,...`` -> typed ``GraphTransporterConfig`` values, for ``--train-options``."""
    from lerobot_graph_transporter.evaluation.reproduce import parse_train_options

    try:
        return parse_train_options(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def _override_row(text: str) -> tuple:
    """``MODEL:name=value,...`` -> (model, ``InferenceOverrides``), for ``--rows``."""
    from lerobot_graph_transporter.evaluation.reproduce import MODEL_CONFIG
    from lerobot_graph_transporter.inference_overrides import labelled_overrides

    return labelled_overrides(text, "MODEL", MODEL_CONFIG)


def _add_dataset_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    """The dataset whose split the imitation error is measured on (imitation and evaluate;
    ``required=False`` where the command checks it, evaluate's --no-imitation needing none)."""
    p.add_argument(
        "--dataset.root",
        dest="dataset_root",
        type=Path,
        required=required,
        help="dataset folder written by `graph-transporter generate`"
        + ("" if required else " (required unless --no-imitation)"),
    )
    p.add_argument(
        "--dataset.repo_id",
        dest="dataset_repo_id",
        default="local/graph_transporter_demos",
        help="that dataset's repo id (user/name)",
    )
    p.add_argument("--split", default="test", choices=["train", "val", "test"], help="split to measure on")


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "imitation",
        help="imitation error (the paper's Table I) of a checkpoint on a dataset split",
        description="e_pick and e_place per object, over all its frames of the split and over those of "
        "each goal shape: pixel distance to the oracle over the image diagonal.",
    )
    p.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder or Hub id")
    _add_dataset_arguments(p)
    add_inference_arguments(p)
    p.add_argument("--batch-size", type=positive_int, default=16, help="frames per forward pass")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:N, mps or xpu")
    p.add_argument(
        "--output", type=output_file(), default=None, help="also write the errors as JSON here (folders made)"
    )
    p.set_defaults(handler=_cmd_imitation)

    from lerobot_graph_transporter.evaluation.protocol import ENV_TASKS, EVAL_SEED

    p = sub.add_parser(
        "evaluate",
        help="imitation error and lerobot-eval success of one checkpoint, as reproduce measures them",
        description=(
            "e_pick / e_place on a dataset split, then lerobot-eval on Rope-v0 and RopeRing-v0 (or the "
            "--objects given) over the same held-out tasks reproduce uses (seeds from --seed on). Each "
            "part is kept in --output-dir and reused, so an interrupted evaluation resumes; summary.json "
            "holds every number (--no-imitation: success alone), for the --objects given and any other "
            "object measured in the same folder before with the same setting and number of tasks."
        ),
    )
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True, help="checkpoint folder")
    _add_dataset_arguments(p, required=False)
    add_inference_arguments(p)
    p.add_argument("--output-dir", type=output_folder, required=True, help="where the measurements are kept")
    p.add_argument("--eval-episodes", type=positive_int, default=100, help="held-out tasks per object")
    p.add_argument(
        "--objects",
        nargs="+",
        choices=list(ENV_TASKS),
        default=list(ENV_TASKS),
        help="objects to measure (e.g. rope alone for a model trained on `generate --objects rope` data)",
    )
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="seed of the first held-out task")
    p.add_argument(
        "--goal-shapes",
        nargs="+",
        default=None,
        metavar="SHAPE",
        help="held-out tasks whose goals are drawn from these shapes only, each object from its own "
        "(rope: line L V N random; ring: circle square moved random; lerobot-eval's --env.goal_shapes), "
        "to measure one kind of goal on many tasks; other tasks than the usual ones, so their own "
        "folders and summary_..._goal_shapes_<shapes>.json; the imitation error is then that of the "
        "split's frames of those shapes (default: the paper's mix of shapes, the usual held-out tasks)",
    )
    p.add_argument(
        "--bead-colors",
        choices=["uniform", "hue"],
        default=None,
        help="how the held-out tasks render the beads (lerobot-eval's --env.bead_colors): uniform, the "
        "paper's one colour, or hue, every bead in its own (the same tasks; for a model trained on "
        "`generate --bead-colors hue`); default: as --dataset.root's images, else as those the "
        "checkpoint was trained on (its train_config.json's dataset, where it is still there), else "
        "uniform. hue runs "
        "have their own folders, imitation_..._hue_beads.json and summary_..._hue_beads.json",
    )
    p.add_argument(
        "--eval-batch-size", type=positive_int, default=2, help="envs lerobot-eval runs in parallel"
    )
    p.add_argument(
        "--no-imitation",
        action="store_true",
        help="success only: skip the imitation error (minutes on the test split; 8 times that with "
        "test-time augmentation), so summary.json has no e_pick / e_place and the table shows n/a, "
        "unless an earlier run in the same folder measured them (then they are kept)",
    )
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:N, mps or xpu")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help=(
            "CPU threads for torch in each measurement (default: all cores for the imitation error, "
            "the cores shared out among the --jobs lerobot-eval runs); give each of several "
            "evaluations run side by side its share, e.g. --jobs 1 --threads 1 for two on 2 cores"
        ),
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=2,
        help="lerobot-eval runs at once, one object each, the CPU cores shared out evenly (1: one "
        "after the other with all cores; two side by side took 9.0 min against 12.1 for 100 tasks "
        "per object on 2 cores, the same episodes, docs/benchmarks.md section 3)",
    )
    p.set_defaults(handler=_cmd_evaluate)

    from lerobot_graph_transporter.evaluation import compare

    compare.add_parser(sub)

    p = sub.add_parser(
        "reproduce",
        help="the paper's experiments end to end (generate, train both models, evaluate, report)",
        description=(
            "Generate the paper-size dataset (or reuse it), train Graph-Transporter and the no-graph "
            "baseline with lerobot-train on the same data, steps and seed, measure imitation error on "
            "the test split and success with lerobot-eval on held-out tasks, and write results.md, "
            "results.json and figures. Every step resumes after an interruption."
        ),
    )
    p.add_argument(
        "--preset",
        choices=["paper", "demo"],
        default="paper",
        help="paper: the paper's experiment; demo: the README's small embedded run (their values "
        "are listed with each flag below)",
    )
    _add_pipeline_args(p)
    p.add_argument(
        "--notes-only",
        action="store_true",
        help=f"only replace the Notes section of results.md in --results-dir by the text of "
        f"{NOTES_FILE} beside it, and exit (no data, training or evaluation)",
    )
    p.set_defaults(handler=lambda a: _reproduce(a, a.preset))

    p = sub.add_parser(
        "demo",
        help="the small embedded run of the whole pipeline (the README's first command)",
        description="reproduce --preset demo: a few dozen tasks, a short training, a few eval episodes.",
    )
    _add_pipeline_args(p)
    p.set_defaults(handler=lambda a: _reproduce(a, "demo"))
