"""Where do a checkpoint's failed episodes go wrong? Roll it out and track the bead distance.

``lerobot-eval`` records success and the number of actions, not how close an episode came.
This rolls a checkpoint out on held-out tasks (seeds from 100,000, one env, batch 1) with
LeRobot's own observation conversion and the checkpoint's processors (``PolicyActor``), records the env's
mean-bead distance after every action, and prints, for solved and failed episodes apart: the
distance at the start, the end and its minimum, the share of actions that made it worse, and
missed picks. ``--output`` keeps the per-episode traces as JSON.

Example: ``python scripts/diagnose_rollouts.py --task RopeRing-v0 --episodes 40
--policy.path outputs/train/gt/checkpoints/last/pretrained_model``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from gym_deformable import MAX_EPISODE_STEPS as MAX_ACTIONS

from lerobot_graph_transporter.demonstrations.dagger import PolicyActor
from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED
from lerobot_graph_transporter.inference_overrides import InferenceOverrides, add_inference_arguments


def rollout(actor: PolicyActor, env, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    actor.reset()
    distances, missed = [info["distance"]], 0
    for _ in range(MAX_ACTIONS):
        obs, _, solved, _, info = env.step(actor(obs))
        distances.append(info["distance"])
        missed += int(not info["pick_succeeded"])
        if solved:
            break
    return {"seed": seed, "success": bool(info["is_success"]), "distances": distances, "missed_picks": missed}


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


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder")
    parser.add_argument("--task", required=True, choices=["Rope-v0", "RopeRing-v0"])
    parser.add_argument("--episodes", type=int, default=40, help="held-out tasks (seeds from 100,000)")
    parser.add_argument("--output", type=Path, default=None, help="write the per-episode traces here")
    add_inference_arguments(parser)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")

    import gymnasium as gym
    from tqdm.auto import tqdm

    actor = PolicyActor(args.policy_path, InferenceOverrides.from_args(args))
    env = gym.make(f"gym_deformable/{args.task}")
    episodes = [
        rollout(actor, env, EVAL_SEED + k)
        for k in tqdm(range(args.episodes), desc=args.task)
    ]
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
    if args.output:
        args.output.write_text(json.dumps(episodes))
        print(f"\ntraces written to {args.output}")


if __name__ == "__main__":
    main()
