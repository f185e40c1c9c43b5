"""Success pooled over training seeds, and pooled comparisons against a reference group.

``graph-transporter compare`` pairs two evaluated checkpoints task by task. A claim about a
model rather than one training run needs its seeds pooled: this prints, per object, each group's
pooled success with its 95 % Wilson interval, and each group against the first: the pooled paired
McNemar test when both groups hold the same number of runs (run i paired with run i, all on the
same held-out tasks), and the unpaired exact Fisher test of the pooled rates always (groups of
different sizes, or different models' seeds, which share no pairing).

Each group is ``LABEL=PATH[,PATH...]`` with the files ``compare`` reads (``evaluate``'s
summary.json or a lerobot-eval folder). The 8,000-step figures of docs/benchmarks.md section 3,
with ``E=docs/evaluations G=graph_transporter S=2400_tasks_step_8000``::

    python scripts/pool_seeds.py \
    "pick_only=$E/${G}_goal_mask_off_at_inference_$S.json,$E/${G}_seed1_goal_mask_off_at_inference_$S.json" \
    "as trained=$E/${G}_rerun_$S.json,$E/${G}_seed1_$S.json" "baseline=$E/baseline_seed1_$S.json"
"""

from __future__ import annotations

import argparse

from lerobot_graph_transporter.evaluation.compare import add_run_group_arguments, common_objects, load_group
from lerobot_graph_transporter.evaluation.metrics import (
    fisher_exact_p,
    mcnemar_exact_p,
    paired_success,
    wilson_interval,
)


def pooled_table(groups: dict[str, list[dict]]) -> str:
    (ref_label, ref_runs), *others = groups.items()
    lines = [
        f"Pooled over each group's runs; tests against {ref_label}",
        "",
        "| object | group | runs | success | 95 % CI | paired gained / lost, p | unpaired Fisher p |",
        "|---|---|---|---|---|---|---|",
    ]
    for obj in common_objects([run for runs in groups.values() for run in runs]):
        ref_ok = [r[obj]["episode_successes"] for r in ref_runs]
        ref_s, ref_n = sum(map(sum, ref_ok)), sum(map(len, ref_ok))
        for label, runs in [(ref_label, ref_runs), *others]:
            ok = [r[obj]["episode_successes"] for r in runs]
            s, n = sum(map(sum, ok)), sum(map(len, ok))
            lo, hi = wilson_interval(s, n)
            paired = fisher = ""
            if label != ref_label:
                fisher = f"{fisher_exact_p(s, n, ref_s, ref_n):.3g}"
                if len(runs) == len(ref_runs):
                    pairs = [paired_success(a, b) for a, b in zip(ok, ref_ok, strict=True)]
                    gained, lost = sum(p["only_a"] for p in pairs), sum(p["only_b"] for p in pairs)
                    paired = f"{gained} / {lost}, {mcnemar_exact_p(gained, lost):.3g}"
            lines.append(
                f"| {obj} | {label} | {len(runs)} | {s} / {n} ({100 * s / n:.1f} %) | "
                f"{100 * lo:.0f}-{100 * hi:.0f} % | {paired} | {fisher} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_group_arguments(parser, seed=False, first_is_reference=True)
    args = parser.parse_args()
    try:
        groups = dict(load_group(g) for g in args.runs)
        if len(groups) < 2:
            parser.error("need at least two groups")
        print(pooled_table(groups))
    except ValueError as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
