"""Learning curves of lerobot-train runs side by side, from their logs (docs/benchmarks.md).

Usage: python scripts/plot_learning_curves.py --out docs/figures/x.png LABEL=TRAIN_LOG [LABEL=TRAIN_LOG ...]
Each TRAIN_LOG is the text lerobot-train printed (what ``reproduce`` keeps as ``train/<model>.log``);
the figure shows the loss and the training-batch argmax pixel errors against the step, and the
last logged values are printed as a markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lerobot_graph_transporter.evaluation import figures, lerobot_runs


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", nargs="+", help="LABEL=PATH pairs, PATH a lerobot-train log")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args()
    logs: dict[str, Path] = {}
    for run in args.runs:
        label, sep, path = run.partition("=")
        if not sep or not Path(path).is_file():
            parser.error(f"expected LABEL=PATH with an existing log file, got {run!r}")
        logs[label] = Path(path)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if figures.learning_curves(logs, args.out) is None:
        parser.error("no logged training steps in any of the logs")
    print("| run | last step | loss | pick px error | place px error |\n|---|---|---|---|---|")
    for label, path in logs.items():
        points = lerobot_runs.learning_curve(path)
        if points:
            last = points[-1]
            pick, place = (last.get(f"{k}_px_error", float("nan")) for k in ("pick", "place"))
            print(f"| {label} | {last['step']:.0f} | {last['loss']:.3f} | {pick:.2f} | {place:.2f} |")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
