"""Is it faster to run lerobot-eval runs side by side? ``reproduce --eval-jobs`` on this machine.

Evaluates one checkpoint on both objects (one lerobot-eval run each, ``--episodes`` held-out
tasks), first one after the other with every core each (``--eval-jobs 1``), then side by side
with the cores shared out (``--eval-jobs 2``, the default), through the same calls ``reproduce``
makes, and prints the wall time of each and whether both modes solved the same tasks, as
markdown lines for docs/benchmarks.md. Run it with nothing else on the machine: the comparison
is the point.

Example: ``python scripts/benchmark_eval_jobs.py --policy-path
outputs/reproduce/train/graph_transporter/checkpoints/last/pretrained_model --episodes 100``
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from lerobot_graph_transporter.evaluation import lerobot_runs
from lerobot_graph_transporter.evaluation.checkpoint import ENV_TASKS, EVAL_SEED, held_out_success


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy-path", type=Path, required=True, help="a checkpoint's pretrained_model")
    parser.add_argument("--episodes", type=int, default=100, help="held-out tasks per object and mode")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="seed of the first held-out task")
    parser.add_argument("--work-dir", type=Path, default=None, help="scratch folder (default: temporary)")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if not (args.policy_path / "config.json").is_file():
        parser.error(f"--policy-path {args.policy_path} holds no config.json")

    work_dir = args.work_dir or Path(tempfile.mkdtemp(prefix="eval_jobs_"))
    print(f"| mode | wall time, {args.episodes} tasks x 2 objects | rope / ring success |")
    print("|---|---|---|")
    outcomes = {}
    for jobs in (1, 2):
        folder = work_dir / f"jobs_{jobs}"
        shutil.rmtree(folder, ignore_errors=True)
        work = {
            obj: lerobot_runs.thread_capped(
                held_out_success,
                checkpoint=args.policy_path,
                obj=obj,
                out=folder / obj,
                eval_episodes=args.episodes,
                seed=args.seed,
                progress=False,
            )
            for obj in ENV_TASKS
        }
        t0 = time.perf_counter()
        measured = lerobot_runs.side_by_side(work, jobs, list(work), "lerobot-eval")
        wall = time.perf_counter() - t0
        outcomes[jobs] = {obj: m["episode_successes"] for obj, m in measured.items()}
        label = "one after the other, all cores each"
        if jobs > 1:
            label = f"side by side, {max(1, (os.cpu_count() or 1) // 2)} thread(s) each"
        rates = " / ".join(f"{100 * m['success_rate']:.0f} %" for m in measured.values())
        print(f"| {label} | {wall / 60:.1f} min | {rates} |", flush=True)
    same = all(outcomes[1][obj] == outcomes[2][obj] for obj in ENV_TASKS)
    print(f"\nsame episode outcomes in both modes: {same}")
    if args.work_dir is None:
        shutil.rmtree(work_dir, ignore_errors=True)


if __name__ == "__main__":
    main()
