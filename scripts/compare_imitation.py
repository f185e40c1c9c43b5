"""Imitation errors of several checkpoints paired on the same frames: is one below another?

``graph-transporter imitation`` gives each checkpoint's mean e_pick / e_place over a split; issue
5 asks whether Graph-Transporter is below the baseline on both, and a difference of a few
thousandths between two means says nothing by itself. This measures every run on the same
frames of one dataset split and prints, per object and error, each run against the first: the
mean difference (run minus reference; negative: the run is closer to the oracle), a 95 % interval
from a bootstrap over episodes and a two-sided sign-flip p-value over episodes
(``metrics.paired_error_difference``: the frames of one demonstration are not independent).

Each run is ``LABEL=PATH`` (a ``pretrained_model`` folder); ``--settings LABEL:name=value,...``
makes that run act with other inference settings (those of ``graph-transporter evaluate``'s
``--policy.*`` flags). Example, the forty-second session's step-8,000 checkpoints on hue data::

    python scripts/compare_imitation.py --dataset.root outputs/s40/both_hue \\
        --dataset.repo_id local/both_hue_s40 --output outputs/s42/imitation_pairs.json \\
        baseline=outputs/s40/train/baseline/checkpoints/008000/pretrained_model \\
        graph=outputs/s40/train/graph_transporter/checkpoints/008000/pretrained_model
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_graph_transporter.evaluation.compare import PAIRED_ERROR_HEADER, paired_error_row
from lerobot_graph_transporter.evaluation.imitation import frame_errors
from lerobot_graph_transporter.evaluation.metrics import paired_errors
from lerobot_graph_transporter.inference_overrides import labelled_overrides


def _run(text: str) -> tuple[str, Path]:
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"{text!r} is not LABEL=PATH")
    if not Path(path).is_dir():
        raise argparse.ArgumentTypeError(f"{path} is not a checkpoint folder (pretrained_model)")
    return label, Path(path)


def pair_runs(errors: dict[str, dict], resamples: int, seed: int) -> list[dict]:
    """Each run after the first against the first, per object and error, on the frames they share
    (all of them: one dataset split)."""
    (reference, ref_errors), *others = errors.items()
    rows = []
    for label, run_errors in others:
        if missing := sorted(set(ref_errors) - set(run_errors)):
            raise ValueError(f"{label} has no frames of {missing}, which {reference} has")
        if single := sorted(obj for obj, ref in ref_errors.items() if len(set(ref["episode"])) < 2):
            raise ValueError(f"need frames from at least two episodes of {single} to test by episode")
        for obj, tests in paired_errors(run_errors, ref_errors, resamples, seed).items():
            rows += [
                {"run": label, "reference": reference, "object": obj, "error": error, **test}
                for error, test in tests.items()
            ]
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.replace("::", ":"),
        epilog="Prints one table; --output also keeps it as JSON.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "runs",
        nargs="+",
        type=_run,
        metavar="LABEL=PATH",
        help="checkpoints to measure, the first is the reference (at least two)",
    )
    parser.add_argument(
        "--dataset.root",
        dest="root",
        type=Path,
        required=True,
        help="the LeRobotDataset written by graph-transporter generate",
    )
    parser.add_argument("--dataset.repo_id", dest="repo_id", required=True, help="its repo id")
    parser.add_argument(
        "--split", default="test", choices=("train", "val", "test"), help="frames to measure (default: test)"
    )
    parser.add_argument(
        "--settings",
        action="append",
        type=labelled_overrides,
        default=[],
        metavar="LABEL:SETTINGS",
        help="inference settings of one run, e.g. graph:inference_masks=pick_only (default: "
        "each checkpoint's own)",
    )
    parser.add_argument(
        "--resamples", type=int, default=10_000, help="bootstrap and sign-flip draws (default: 10000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of those draws (default: 0)")
    parser.add_argument("--device", default="cpu", help="torch device of the checkpoints (default: cpu)")
    parser.add_argument("--output", type=Path, default=None, help="JSON file for the table (default: none)")
    args = parser.parse_args(argv)
    labels = [label for label, _ in args.runs]
    if len(args.runs) < 2 or len(set(labels)) != len(labels):
        parser.error("give at least two runs, each with its own label")
    if args.resamples < 1:
        parser.error(f"--resamples must be >= 1, got {args.resamples}")
    settings = dict(args.settings)
    if unknown := set(settings) - set(labels):
        parser.error(f"--settings for runs not given: {sorted(unknown)}")

    errors = {
        label: frame_errors(
            path, args.root, args.repo_id, args.split, device=args.device, overrides=settings.get(label)
        )
        for label, path in args.runs
    }
    rows = pair_runs(errors, args.resamples, args.seed)
    print(
        f"Paired on the {args.split} frames (difference: run minus reference; p: sign flips over episodes)\n"
    )
    print("\n".join(PAIRED_ERROR_HEADER))
    for r in rows:
        print(paired_error_row(r["object"], r["error"], r["run"], r["reference"], r))
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps({"split": args.split, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
