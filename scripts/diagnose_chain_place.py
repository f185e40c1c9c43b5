"""How far from the picked bead's target does each place rule put it? Per goal shape.

Rolls a checkpoint out (``PolicyActor``, as ``lerobot-eval`` runs it) on tasks from ``--seed``
(default 300,000: not the evaluation's tasks) and, at every state, takes the bead nearest the
policy's pick and its target under the oracle's best correspondence. It then measures the
distance from that target of: the policy's own place; the chain transfer (``model.chain``) over
the policy's learned keypoints; over the simulator's beads sub-sampled to 16 (exact points, an
upper reference); and over the images' object pixels (``chain_place``, what
``--policy.place_source=chain`` does). Prints, per goal shape, the median distance and the share
of places within the success threshold (1.64 cm). The policy acts with its own place throughout,
so every rule is judged on the same states.

Example: ``python scripts/diagnose_chain_place.py --policy.path
outputs/se2_scratch/train/checkpoints/008000/pretrained_model --task Rope-v0 --episodes 25``
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import gymnasium as gym
import numpy as np
from gym_deformable import camera
from gym_deformable import oracle as oracle_lib
from gym_deformable.camera import SUCCESS_THRESHOLD_M

from lerobot_graph_transporter.model.chain import ChainTransfer, chain_place

RULES = ("policy", "chain_learned_keypoints", "chain_simulator_beads", "chain_object_pixels")


def state_errors(actor, batch: dict, obs: dict, env, action: np.ndarray) -> dict[str, float]:
    """Distance (m) from the picked bead's target of each rule's place, for one state
    (``batch``: the policy's input for ``obs``, ``PolicyActor.preprocess``)."""
    import torch

    from lerobot_graph_transporter.model.keypoints import keypoints_to_pixels
    from lerobot_graph_transporter.modeling_graph_transporter import ground_truth_keypoints

    u = env.unwrapped
    closed, current, goal = u.is_ring, u.chain.xy(), u.goal_xy
    size = obs["pixels"]["top"].shape[0]

    def pixels(keypoints: tuple) -> list[np.ndarray]:
        return [keypoints_to_pixels(k[0], size, size).numpy() for k in keypoints]

    with torch.no_grad():
        kp_current, kp_goal = pixels(actor.policy.keypoints(batch))
    state = torch.from_numpy(np.asarray(obs["environment_state"], dtype=np.float32))[None]
    beads_current, beads_goal = pixels(ground_truth_keypoints(state, 16, size, size))
    pick = action[:2]
    perm = oracle_lib.best_correspondence(current, goal, closed)
    k = int(np.argmin(np.linalg.norm(current[perm] - pick, axis=1)))
    target, pick_px = goal[k], camera.table_to_pixel(pick)
    on_beads = ChainTransfer(beads_current, beads_goal, closed)
    pixels = chain_place(
        obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, np.floor(pick_px), closed, u.n_beads
    )
    places = {
        "policy": action[2:],
        "chain_learned_keypoints": camera.pixel_to_table(ChainTransfer(kp_current, kp_goal, closed)(pick_px)),
        "chain_simulator_beads": camera.pixel_to_table(on_beads(pick_px)),
        "chain_object_pixels": camera.pixel_to_table(pixels) if pixels is not None else np.full(2, np.inf),
    }
    return {rule: float(np.linalg.norm(place - target)) for rule, place in places.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder")
    parser.add_argument("--task", default="Rope-v0", choices=["Rope-v0", "RopeRing-v0"])
    parser.add_argument("--episodes", type=int, default=25)
    parser.add_argument("--seed", type=int, default=300_000, help="seed of the first task")
    parser.add_argument("--actions", type=int, default=8, help="actions per episode at most")
    parser.add_argument(
        "--policy.inference_masks", dest="inference_masks", default="pick_only", help="as for evaluate"
    )
    parser.add_argument("--output", type=Path, help="also write every state's distances as JSON")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.actions < 1:
        parser.error("--episodes and --actions must be >= 1")

    import gym_deformable  # noqa: F401  (registers the envs)
    import torch

    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
    from lerobot_graph_transporter.demonstrations.dagger import PolicyActor
    from lerobot_graph_transporter.inference_overrides import InferenceOverrides

    if not GraphTransporterConfig.from_pretrained(args.policy_path).use_graph:
        parser.error(
            f"{args.policy_path} is a Transporter without graph: it has no learned keypoints to compare"
        )
    torch.manual_seed(0)
    actor = PolicyActor(args.policy_path, InferenceOverrides(inference_masks=args.inference_masks))
    env = gym.make(f"gym_deformable/{args.task}", disable_env_checker=True)
    rows = []
    for e in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + e)
        for step in range(args.actions):
            batch = actor.preprocess(obs)
            action = actor.act(batch)
            rows.append(
                {
                    "seed": args.seed + e,
                    "shape": env.unwrapped.task_plan.shape,
                    "step": step,
                    **state_errors(actor, batch, obs, env, action),
                }
            )
            obs, _, solved, _, _ = env.step(action)
            if solved:
                break
    env.close()
    by_shape = defaultdict(list)
    for row in rows:
        by_shape[row["shape"]].append(row)
    print("| goal shape | states | " + " | ".join(f"{r}: median cm, share < 1.64 cm" for r in RULES) + " |")
    print("|---|---|" + "---|" * len(RULES))
    for shape, group in sorted(by_shape.items()):
        cells = []
        for rule in RULES:
            d = np.array([r[rule] for r in group])
            cells.append(f"{100 * np.median(d):.1f}, {np.mean(d < SUCCESS_THRESHOLD_M):.2f}")
        print(f"| {shape} | {len(group)} | " + " | ".join(cells) + " |")
    if args.output:
        args.output.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
