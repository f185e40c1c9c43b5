"""Where do a checkpoint's failed episodes go wrong? Roll it out and track the bead distance.

``lerobot-eval`` records success and the number of actions, not how close an episode came.
This rolls a checkpoint out on held-out tasks (seeds from ``--seed``, 100,000 by default; one env,
batch 1) with LeRobot's own observation conversion and the checkpoint's processors
(``PolicyActor``), records the env's mean-bead distance after every action, and prints, for solved
and failed episodes apart: the distance at the start, the end and its minimum, the share of
actions that made it worse, and missed picks. ``--output`` keeps the per-episode traces as JSON.

Each action is also scored against the simulator's truth (``action_record``): under the best bead
correspondence, how the picked bead ranks by its error (1: the bead the oracle would pick), how far
the place lands from that bead's target and from the goal's bead curve (a place on the curve but
far from the target is off along the object, as an arc-length reading would be), where the bead
ends after the release, and whether the best correspondence changed (a ring turned along itself).

Example: ``python scripts/diagnose_rollouts.py --task RopeRing-v0 --episodes 40
--policy.path outputs/train/gt/checkpoints/last/pretrained_model``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from gym_deformable import MAX_EPISODE_STEPS as MAX_ACTIONS
from gym_deformable.objects import BEAD_COLORS
from gym_deformable.oracle import best_correspondence

from lerobot_graph_transporter.demonstrations.dagger import PolicyActor
from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED
from lerobot_graph_transporter.inference_overrides import InferenceOverrides, add_inference_arguments


def rollout(actor: PolicyActor, env, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    actor.reset()
    sim = env.unwrapped
    distances, missed, actions = [info["distance"]], 0, []
    for _ in range(MAX_ACTIONS):
        before, action = sim.chain.xy(), actor(obs)
        obs, _, solved, _, info = env.step(action)
        actions.append(action_record(before, sim.goal_xy, sim.is_ring, action, sim.chain.xy()))
        distances.append(info["distance"])
        missed += int(not info["pick_succeeded"])
        if solved:
            break
    return {
        "seed": seed,
        "success": bool(info["is_success"]),
        "distances": distances,
        "missed_picks": missed,
        "actions": actions,
    }


def _distance_to_curve(points: np.ndarray, curve: np.ndarray, closed: bool) -> np.ndarray:
    """Each of ``points``' distance to the polyline through ``curve`` (closed: back to its start)."""
    ends = np.concatenate([curve, curve[:1]]) if closed else curve
    a, ab = ends[:-1], np.diff(ends, axis=0)
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1).min(axis=1)


def action_record(
    current: np.ndarray, goal: np.ndarray, is_ring: bool, action: np.ndarray, after: np.ndarray
) -> dict:
    """One action against the truth, in cm: the bead nearest the pick, its error and rank among
    the beads' errors (best correspondence), the worst error, the place's distance from that bead's
    target and from the goal curve, the bead's error after, and whether the correspondence changed."""
    perm = best_correspondence(current, goal, is_ring)  # current[perm[k]] belongs at goal[k]
    errors = np.linalg.norm(current[perm] - goal, axis=-1)
    pick, place = np.asarray(action[:2], dtype=np.float64), np.asarray(action[2:4], dtype=np.float64)
    bead = int(np.argmin(np.linalg.norm(current - pick, axis=-1)))
    k = int(np.flatnonzero(perm == bead)[0])
    return {
        "picked_error_cm": 100 * float(errors[k]),
        "picked_rank": int((errors > errors[k]).sum()) + 1,
        "worst_error_cm": 100 * float(errors.max()),
        "place_to_target_cm": 100 * float(np.linalg.norm(place - goal[k])),
        "place_off_goal_curve_cm": 100 * float(_distance_to_curve(place[None], goal, is_ring)[0]),
        "bead_error_after_cm": 100 * float(np.linalg.norm(after[bead] - goal[k])),
        "correspondence_changed": bool((best_correspondence(after, goal, is_ring) != perm).any()),
    }


ACTION_COLUMNS = {
    "picked_rank": "picked bead's rank by error (median)",
    "picked_error_cm": "its error (cm, median)",
    "worst_error_cm": "worst bead's (cm, median)",
    "place_to_target_cm": "place to its target (cm, median)",
    "place_off_goal_curve_cm": "place off the goal curve (cm, median)",
    "bead_error_after_cm": "bead's error after (cm, median)",
    "correspondence_changed": "correspondence changed (share)",
}


def action_row(label: str, episodes: list[dict]) -> str:
    steps = [a for e in episodes for a in e["actions"]]
    if not steps:
        return f"| {label} | 0 |" + " |" * len(ACTION_COLUMNS)
    cells = [
        f"{np.mean([a[key] for a in steps]):.0%}"
        if key == "correspondence_changed"
        else f"{np.median([a[key] for a in steps]):.1f}"
        for key in ACTION_COLUMNS
    ]
    return f"| {label} | {len(steps)} | " + " | ".join(cells) + " |"


def summary_row(label: str, episodes: list[dict]) -> str:
    if not episodes:
        return f"| {label} | 0 | | | | | | |"
    cm = [np.asarray(e["distances"]) * 100 for e in episodes]
    worse = np.mean([np.mean(np.diff(d) > 0) for d in cm])
    worse_5mm = np.mean([np.mean(np.diff(d) > 0.5) for d in cm])
    missed = sum(e["missed_picks"] for e in episodes) / sum(len(d) - 1 for d in cm)
    start, end = np.mean([d[0] for d in cm]), np.median([d[-1] for d in cm])
    closest = np.median([d.min() for d in cm])
    return (
        f"| {label} | {len(episodes)} | {start:.1f} | {end:.1f} | {closest:.1f} | {worse:.0%} "
        f"| {worse_5mm:.0%} | {missed:.0%} |"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder")
    parser.add_argument("--task", required=True, choices=["Rope-v0", "RopeRing-v0"])
    parser.add_argument("--episodes", type=int, default=40, help="held-out tasks (seeds from --seed on)")
    parser.add_argument(
        "--seed",
        type=int,
        default=EVAL_SEED,
        help=f"seed of the first task (default {EVAL_SEED}, evaluate's held-out tasks; 300000: tuning tasks)",
    )
    parser.add_argument(
        "--bead-colors",
        choices=BEAD_COLORS,
        default="uniform",
        help="the env's rendering: hue for a model trained on `generate --bead-colors hue`",
    )
    parser.add_argument("--output", type=Path, default=None, help="write the per-episode traces here")
    add_inference_arguments(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")

    import gymnasium as gym
    from tqdm.auto import tqdm

    actor = PolicyActor(args.policy_path, InferenceOverrides.from_args(args))
    env = gym.make(f"gym_deformable/{args.task}", bead_colors=args.bead_colors)
    episodes = [rollout(actor, env, args.seed + k) for k in tqdm(range(args.episodes), desc=args.task)]
    env.close()
    solved = [e for e in episodes if e["success"]]
    failed = [e for e in episodes if not e["success"]]
    print(f"{args.task}: {len(solved)} / {len(episodes)} solved within {MAX_ACTIONS} actions\n")
    print(
        "| episodes | n | start (cm, mean) | end (cm, median) | closest (cm, median) "
        "| actions that worsen | ... by > 5 mm | missed picks |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print(summary_row("solved", solved))
    print(summary_row("failed", failed))
    print("\n| actions of the episodes | n | " + " | ".join(ACTION_COLUMNS.values()) + " |")
    print("|---|---|" + "---|" * len(ACTION_COLUMNS))
    print(action_row("solved", solved))
    print(action_row("failed", failed))
    if args.output:
        args.output.write_text(json.dumps(episodes))
        print(f"\ntraces written to {args.output}")


if __name__ == "__main__":
    main()
