"""``graph-transporter``: the project's command line (generate, episodes, merge,
pretrain-detector, export-detector, imitation, evaluate, compare, reproduce, demo). Training and
evaluation go through LeRobot's own ``lerobot-train`` and ``lerobot-eval``; these commands prepare
data for them and gather their results."""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
from pathlib import Path

from lerobot_graph_transporter.argument_types import (
    check_device,
    device_name,
    new_folder,
    output_file,
    output_folder,
    positive_float,
    positive_int,
)

DEFAULT_ROOT = Path("outputs/datasets/graph_transporter_demos")
DEFAULT_REPO_ID = "local/graph_transporter_demos"


def _add_generate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "generate",
        help="generate oracle demonstrations as a LeRobotDataset",
        description=(
            "Run the oracle (the paper's Algorithm 1) on random rope and rope-ring tasks and save "
            "every action as a LeRobotDataset frame. Defaults follow the paper: 500 tasks per "
            "object, split 400/50/50. Interrupted runs resume where they stopped when the same "
            "command is run again. With --policy.path the episodes are a trained checkpoint's "
            "rollouts labelled by the oracle instead (DAgger; docs/design.md)."
        ),
    )
    p.add_argument("--root", type=output_folder, default=DEFAULT_ROOT, help="dataset folder")
    p.add_argument("--repo-id", default=DEFAULT_REPO_ID, help="dataset repo id (user/name)")
    p.add_argument("--tasks-per-object", type=int, default=500, help="tasks for each object")
    p.add_argument("--objects", nargs="+", default=["rope", "ring"], choices=["rope", "ring"], help="objects")
    p.add_argument(
        "--goal-shapes",
        nargs="+",
        default=None,
        metavar="SHAPE",
        help="draw the goals from these shapes only, each object from its own (rope: line L V N random; "
        "ring: circle square moved random), e.g. `--objects rope --goal-shapes N` for extra data on one "
        "kind of goal, to `merge` with a full dataset (default: the paper's mix)",
    )
    p.add_argument(
        "--bead-colors",
        choices=["uniform", "hue"],
        default="uniform",
        help="uniform: the paper's one-colour object; hue: every bead in its own hue, the same tasks, "
        "physics and oracle actions, so the images say which bead lies where (docs/design.md "
        '"Beads told apart by colour"; evaluate such a model with --env.bead_colors=hue)',
    )
    p.add_argument("--seed", type=int, default=0, help="base seed: same seed, same dataset")
    p.add_argument("--val-fraction", type=float, default=0.1, help="share of tasks held out for val")
    p.add_argument("--test-fraction", type=float, default=0.1, help="share held out for test")
    p.add_argument("--workers", type=int, default=1, help="parallel simulation processes")
    p.add_argument(
        "--task-range",
        default=None,
        help="START:END slice of the task plan, to shard generation across machines (default: the "
        "whole plan)",
    )
    p.add_argument(
        "--policy.path",
        dest="policy_path",
        default=None,
        help="DAgger: let this checkpoint act and record the oracle's action for every state it "
        "visits (episodes kept whether solved or not), instead of the oracle's own demonstrations. "
        "Combine with the demonstrations by `graph-transporter merge` and fine-tune on both",
    )
    from lerobot_graph_transporter.inference_overrides import add_inference_arguments

    add_inference_arguments(p, condition="with --policy.path: ")
    p.add_argument(
        "--oracle-share",
        type=float,
        default=0.0,
        help="with --policy.path: chance that a step executes the oracle's action instead (DAgger's beta)",
    )
    p.add_argument("--push-to-hub", action="store_true", help="upload the dataset when done")
    p.add_argument("--private", action="store_true", help="with --push-to-hub: a private repo")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _cmd_generate(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.demonstrations.generate import generate
    from lerobot_graph_transporter.demonstrations.plan import GenerationPlan
    from lerobot_graph_transporter.inference_overrides import InferenceOverrides

    if args.private and not args.push_to_hub:
        raise ValueError("--private applies to the upload: give it with --push-to-hub")
    plan = GenerationPlan(
        tasks_per_object=args.tasks_per_object,
        objects=tuple(args.objects),
        seed=args.seed,
        val_fraction=args.val_fraction,
        test_fraction=args.test_fraction,
        behaviour_policy=None if args.policy_path is None else str(args.policy_path),
        oracle_share=args.oracle_share,
        goal_shapes=None if args.goal_shapes is None else tuple(args.goal_shapes),
        bead_colors=args.bead_colors,
        **InferenceOverrides.from_args(args).given(),
    )
    _check_repo_id(args.repo_id)
    sizes, fractions = plan.split_sizes(), {"val": plan.val_fraction, "test": plan.test_fraction}
    if empty := [split for split, share in fractions.items() if share > 0 and sizes[split] == 0]:
        print(
            f"note: --tasks-per-object {plan.tasks_per_object} leaves no task for the {' and '.join(empty)} "
            "split (3 or more give each a task); `imitation` measures the test split",
            file=sys.stderr,
        )
    report = generate(
        args.root,
        args.repo_id,
        plan,
        workers=args.workers,
        task_range=args.task_range,
        progress=not args.no_progress,
    )
    if report.already_complete:
        print(f"{args.root} is already complete; nothing to do.")
    print(report.summary())
    if args.push_to_hub:
        from lerobot_graph_transporter.hub import push_dataset

        url = push_dataset(args.root, args.repo_id, private=args.private)
        print(f"pushed to {url}")
    return 0


def _check_repo_id(repo_id: str) -> None:
    parts = repo_id.split("/")
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"--repo-id must look like user/name, got {repo_id!r}")


def _add_episodes(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "episodes",
        help="print the episode indices of a split, for lerobot-train --dataset.episodes",
        description=(
            "Print the episode indices of one split (and/or object) as a JSON list, e.g. "
            'lerobot-train ... --dataset.episodes="$(graph-transporter episodes --root R --split '
            'train)"'
        ),
    )
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="dataset folder")
    p.add_argument("--split", choices=["train", "val", "test"], help="only this split (default: all)")
    p.add_argument("--object", choices=["rope", "ring"], help="only this object (default: both)")


def _cmd_episodes(args: argparse.Namespace) -> int:
    import json
    from collections import Counter

    from lerobot_graph_transporter.demonstrations.generate import episodes_of, load_sidecar

    episodes = episodes_of(args.root, args.split, args.object)
    if not episodes:
        # An empty list would reach lerobot-train as --dataset.episodes=[]: refuse it here.
        counts = Counter((e["split"], e["object"]) for e in load_sidecar(args.root)["episodes"])
        held = ", ".join(f"{split} {obj}: {n}" for (split, obj), n in sorted(counts.items())) or "none"
        wanted = " ".join(f"--{k} {v}" for k, v in (("split", args.split), ("object", args.object)) if v)
        raise ValueError(f"{args.root} has no episodes for {wanted} (episodes it holds: {held})")
    print(json.dumps(episodes, separators=(",", ":")))
    return 0


def _add_merge(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "merge",
        help="merge datasets: shards (--task-range) of one plan, or demonstrations with DAgger rollouts",
        description=(
            "Merge datasets made by `graph-transporter generate`, using LeRobot's aggregate_datasets, "
            "and carry the object / split bookkeeping along. Shards of one plan (`generate "
            "--task-range` with the same settings) must not overlap; datasets of different plans "
            "(e.g. the oracle's demonstrations and `generate --policy.path` rollouts) are combined "
            "as they are, each episode keeping its split."
        ),
    )
    p.add_argument("shards", nargs="+", type=Path, help="dataset folders, in the order wanted")
    p.add_argument("--root", type=new_folder, required=True, help="new folder for the merged dataset")
    p.add_argument("--repo-id", default=DEFAULT_REPO_ID, help="repo id of the merged dataset")


def _cmd_merge(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.demonstrations.generate import merge

    _check_repo_id(args.repo_id)
    print(merge(args.shards, args.root, args.repo_id).summary())
    return 0


def _add_export_detector(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-detector",
        help="save a trained checkpoint's keypoint detector, for --policy.detector_path",
        description=(
            "Write the keypoint detector of a Graph-Transporter checkpoint as a .safetensors file, "
            "so that another run can start from it: lerobot-train ... --policy.detector_path=FILE "
            "[--policy.train_detector=false]."
        ),
    )
    p.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder or Hub id")
    p.add_argument(
        "--output", type=output_file(".safetensors"), required=True, help="the .safetensors file to write"
    )


def _cmd_export_detector(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.keypoint_pretraining import save_detector
    from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy

    policy = GraphTransporterPolicy.from_pretrained(args.policy_path)
    if policy.detector is None:
        raise ValueError(
            f"{args.policy_path} has no learned keypoint detector (use_graph=false or ground truth)"
        )
    save_detector(policy.detector, args.output)
    print(f"wrote {args.output}")
    return 0


def _add_pretrain_detector(sub: argparse._SubParsersAction) -> None:
    from lerobot_graph_transporter.keypoint_pretraining_config import DetectorTraining

    d = DetectorTraining()
    p = sub.add_parser(
        "pretrain-detector",
        help="train the unsupervised keypoint detector alone, for --policy.detector_path",
        description=(
            "Train the Kulkarni-style keypoint detector on the train split of a dataset made by "
            "`graph-transporter generate` (reconstructing each frame's successor), write it as "
            ".safetensors plus a .json report (loss, keypoint coverage on the val split), and print "
            "the lerobot-train flags that use it frozen. Interrupted runs resume."
        ),
    )
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="dataset folder")
    p.add_argument("--repo-id", default=DEFAULT_REPO_ID, help="dataset repo id (user/name)")
    p.add_argument(
        "--output", type=output_file(".safetensors"), required=True, help="the .safetensors file to write"
    )
    p.add_argument("--steps", type=positive_int, default=d.steps, help="optimizer steps")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size, help="frame pairs per step")
    p.add_argument("--lr", type=positive_float, default=d.lr, help="Adam learning rate")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of weights and sampling")
    p.add_argument(
        "--num-keypoints", type=positive_int, default=d.num_keypoints, help="keypoints (policy's too)"
    )
    p.add_argument("--width", type=positive_int, default=d.width, help="channels (policy's detector_width)")
    p.add_argument(
        "--mask-std", type=positive_float, default=d.mask_std, help="Gaussian std (policy's mask_std)"
    )
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:N, mps or xpu")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _cmd_pretrain_detector(args: argparse.Namespace) -> int:
    from lerobot_graph_transporter.keypoint_pretraining import DetectorTraining, pretrain_detector

    _check_repo_id(args.repo_id)
    check_device(args.device)
    settings = DetectorTraining(
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        num_keypoints=args.num_keypoints,
        width=args.width,
        mask_std=args.mask_std,
    )
    report = pretrain_detector(
        args.root, args.repo_id, args.output, settings, progress=not args.no_progress, device=args.device
    )
    val = report["val"]
    print(
        f"wrote {args.output}: loss {report['final_loss']:.5f}, val bead coverage "
        f"{val['bead_coverage']:.0%}, keypoint precision {val['keypoint_precision']:.0%}, "
        f"{report['train_seconds'] / 60:.1f} min"
    )
    print("use it with: lerobot-train ... " + " ".join(report["policy_flags"]))
    return 0


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, but not the meaningless "(default: None)" of required or unset options nor a
    second one after a help text that says its own; wraps without splitting a word, a flag or a
    command name, so that the examples in the help can be copied as printed."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.required or action.default is None or "(default:" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_long_words=False, break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return textwrap.fill(
            " ".join(text.split()),
            width,
            initial_indent=indent,
            subsequent_indent=indent,
            break_long_words=False,
            break_on_hyphens=False,
        )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graph-transporter",
        description=(
            "Graph-Transporter for LeRobot. Generate demonstrations here; train with "
            "`lerobot-train --policy.type=graph_transporter` and evaluate with "
            "`lerobot-eval --env.type=deformable`."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_generate(sub)
    _add_episodes(sub)
    _add_merge(sub)
    _add_export_detector(sub)
    _add_pretrain_detector(sub)
    from lerobot_graph_transporter.evaluation import commands as eval_commands

    eval_commands.add_parsers(sub)
    for command in sub.choices.values():
        command.formatter_class = HelpFormatter
    return parser


COMMANDS = {
    "generate": _cmd_generate,
    "episodes": _cmd_episodes,
    "merge": _cmd_merge,
    "export-detector": _cmd_export_detector,
    "pretrain-detector": _cmd_pretrain_detector,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = COMMANDS.get(args.command) or args.handler
    try:
        return handler(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"graph-transporter {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\ngraph-transporter {args.command}: interrupted; run the same command again to resume.",
            file=sys.stderr,
        )
        return 130
    except BrokenPipeError:
        # The reader closed the pipe (``graph-transporter episodes ... | head``): nothing is wrong,
        # so no traceback; stdout goes to devnull so the interpreter's final flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:  # (after BrokenPipeError, an OSError) a full disk, a folder gone: no traceback
        where = f"{e.filename}: " if e.filename else ""
        print(f"graph-transporter {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
