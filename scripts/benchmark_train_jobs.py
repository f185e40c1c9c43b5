"""Is it faster to train the two models side by side? ``reproduce --train-jobs`` on this machine.

Trains Graph-Transporter (frozen pretrained detector) and the no-graph baseline for a few steps,
first one after the other with every core each (``--train-jobs 1``), then side by side with the
cores shared out (``--train-jobs 2``, the default), through the same ``lerobot-train`` calls
``reproduce`` makes, and prints wall time and median ``updt_s`` of each as markdown lines for
docs/benchmarks.md. Run it with nothing else on the machine: the comparison is the point.

Example: ``python scripts/benchmark_train_jobs.py --dataset-root outputs/reproduce/dataset
--repo-id local/graph_transporter_paper --detector outputs/reproduce/detector/detector.safetensors``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from lerobot_graph_transporter.demonstrations.generate import episodes_of
from lerobot_graph_transporter.evaluation import lerobot_runs
from lerobot_graph_transporter.evaluation.reproduce import MODEL_ARGS


def median_update_seconds(log: Path, skip: int) -> float:
    """Median ``updt_s`` of the logged steps after the first ``skip`` (start-up is slower)."""
    values = [p["updt_s"] for p in lerobot_runs.learning_curve(log) if p["step"] > skip and "updt_s" in p]
    return statistics.median(values) if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset-root", type=Path, required=True, help="a `generate` dataset")
    parser.add_argument("--repo-id", required=True, help="that dataset's repo id")
    parser.add_argument("--detector", type=Path, required=True, help="a pretrained detector.safetensors")
    parser.add_argument("--steps", type=int, default=200, help="training steps per model and mode")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--work-dir", type=Path, default=None, help="scratch folder (default: temporary)")
    args = parser.parse_args()
    if args.steps < 20:
        parser.error("--steps must be >= 20 (the median skips the first 10)")
    if not args.detector.is_file():
        parser.error(f"--detector {args.detector} is not a file")

    work = args.work_dir or Path(tempfile.mkdtemp(prefix="train_jobs_"))
    episodes = episodes_of(args.dataset_root, "train")
    # The detector's default sizes, as `graph-transporter pretrain-detector` trains it.
    detector_flags = [f"--policy.detector_path={args.detector}", "--policy.train_detector=false"]
    policy_args = {**MODEL_ARGS, "graph_transporter": [*MODEL_ARGS["graph_transporter"], *detector_flags]}
    print(f"| mode | wall time, {args.steps} steps x 2 models | median updt_s graph / baseline |")
    print("|---|---|---|")
    for jobs in (1, 2):
        folder = work / f"jobs_{jobs}"
        shutil.rmtree(folder, ignore_errors=True)
        runs = {
            model: dict(
                train_dir=folder / model,
                dataset_root=args.dataset_root,
                repo_id=args.repo_id,
                episodes=episodes,
                steps=args.steps,
                batch_size=args.batch_size,
                seed=0,
                policy_args=policy_args[model],
                log_freq=10,
                save_freq=args.steps,
                echo=False,
            )
            for model in ("graph_transporter", "baseline")
        }
        t0 = time.perf_counter()
        lerobot_runs.train_side_by_side(runs, jobs=jobs)
        wall = time.perf_counter() - t0
        medians = [median_update_seconds(folder / f"{m}.log", skip=10) for m in runs]
        threads = max(1, (os.cpu_count() or 1) // 2)
        label = "one after the other, all cores each"
        if jobs > 1:
            label = f"side by side, {threads} thread(s) each"
        print(f"| {label} | {wall / 60:.1f} min | {medians[0]:.2f} / {medians[1]:.2f} s |", flush=True)
    if args.work_dir is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
