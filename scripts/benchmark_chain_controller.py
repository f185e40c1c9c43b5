"""What does geometry alone achieve? The oracle's rule on chains read from the images.

``model.chain.chain_action`` orders each image's object pixels into a chain, picks the point
farthest from its arc-length target on the goal chain and places it there: Algorithm 1 with
image chains in place of the simulator's beads, nothing learned. This rolls it out on the
held-out tasks ``graph-transporter evaluate`` uses (seeds from ``--seed``, one env, up to 20
actions) and prints the success rate per object and goal shape, and the mean number of actions
of the successful episodes. It tells how much of a policy's success with ``--policy.place_source=
chain`` is the learned pick's.

``--bead-colors hue`` asks what the images lack: the env renders every bead in its own hue (the
same tasks and physics), and the same rule reads each point's place along the object from its
colour instead of from a chain (``--links hue``, its default there: ``model.chain.HueTransfer``,
as ``--policy.chain_links=hue``), so beads where strokes touch are told apart.
``--image-size`` renders the same scene finer.

Example: ``python scripts/benchmark_chain_controller.py --episodes 100 --seed 100000
--output docs/evaluations/chain_controller_tasks_100000.json`` (``--links on_object`` for chains
whose links follow the object, as ``--policy.chain_links=on_object``).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np
from gym_deformable import MAX_EPISODE_STEPS, camera
from gym_deformable.fingerprint import simulation_fingerprint
from gym_deformable.objects import BEAD_COLORS
from tqdm.auto import tqdm

from lerobot_graph_transporter.evaluation.checkpoint import EVAL_SEED
from lerobot_graph_transporter.evaluation.metrics import wilson_interval
from lerobot_graph_transporter.model.chain import CHAIN_LINKS, chain_action

TASKS = {"rope": "gym_deformable/Rope-v0", "ring": "gym_deformable/RopeRing-v0"}


def episode(env, seed: int, links: str = "straight") -> dict:
    """One task with the chain controller (its chains joined as ``links`` says, read from the
    env's images at their own size); the env's success, actions used and goal shape."""
    obs, info = env.reset(seed=seed)
    unwrapped = env.unwrapped
    closed, count, size = unwrapped.is_ring, unwrapped.n_beads, unwrapped.image_size
    actions = 0
    while not info["is_success"] and actions < MAX_EPISODE_STEPS:
        current, goal = obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0
        act = chain_action(current, goal, closed, count, links)
        if act is None:  # nothing to see: count it as a failed episode
            break
        pick, place = (camera.pixel_to_table(rc, size) for rc in act)
        obs, _, _, _, info = env.step(np.concatenate([pick, place]).astype(np.float32))
        actions += 1
    return {
        "seed": seed,
        "shape": unwrapped.task_plan.shape,
        "success": bool(info["is_success"]),
        "actions": actions,
    }


def summary(
    results: dict[str, list[dict]],
    seed: int,
    links: str = "straight",
    image_size: int = camera.IMAGE_SIZE,
    bead_colors: str = "uniform",
) -> dict:
    """``graph-transporter evaluate``'s summary.json layout (without the imitation errors)."""
    out: dict = {
        "controller": "model.chain.chain_action",
        "seed": seed,
        "chain_links": links,
        "image_size": image_size,
        "bead_colors": bead_colors,
    }
    for obj, episodes in results.items():
        solved = [e for e in episodes if e["success"]]
        out[obj] = {
            "n_tasks": len(episodes),
            "successes": len(solved),
            "success_rate": len(solved) / len(episodes),
            "mean_actions_successful": float(np.mean([e["actions"] for e in solved])) if solved else None,
            "episode_successes": [e["success"] for e in episodes],
            "episode_actions": [float(e["actions"]) for e in episodes],
            "episode_shapes": [e["shape"] for e in episodes],
            "simulation_fingerprint": simulation_fingerprint(),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=100, help="held-out tasks per object")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="seed of the first task")
    parser.add_argument("--objects", nargs="+", default=list(TASKS), choices=list(TASKS), help="env tasks")
    parser.add_argument(
        "--output",
        type=Path,
        help="also write the outcomes as JSON in graph-transporter evaluate's summary format (per "
        "object: successes, episode_successes, episode_actions, ...; plus each episode's goal shape), "
        "so that graph-transporter compare, scripts/pool_seeds.py and scripts/success_by_shape.py read it",
    )
    parser.add_argument(
        "--links",
        default=None,
        choices=CHAIN_LINKS,
        help="how each image's points are joined into a chain (as --policy.chain_links): straight, "
        "on_object (links across the table cost more), or hue (each point's place read from its "
        "colour; --bead-colors hue only); default: hue with --bead-colors hue, else straight",
    )
    parser.add_argument(
        "--image-size",
        type=int,
        default=camera.IMAGE_SIZE,
        help=f"side of the env's square images in pixels (default {camera.IMAGE_SIZE}, the policy's): "
        "how much the chains gain from a finer view of the same scene",
    )
    parser.add_argument(
        "--bead-colors",
        default="uniform",
        choices=BEAD_COLORS,
        help="uniform: the paper's object, one colour (default); hue: every bead its own hue, read "
        "back by --links hue unless --links says otherwise",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.image_size < 16:
        parser.error("--image-size must be >= 16")
    if args.links is None:
        args.links = "hue" if args.bead_colors == "hue" else "straight"
    if args.links == "hue" and args.bead_colors != "hue":
        parser.error("--links hue reads the beads' own hues: it needs --bead-colors hue")
    results = {}
    for obj in args.objects:
        env = gym.make(
            TASKS[obj], disable_env_checker=True, image_size=args.image_size, bead_colors=args.bead_colors
        )
        episodes = [
            episode(env, args.seed + i, args.links)
            for i in tqdm(range(args.episodes), desc=f"chain controller, {obj}", disable=args.no_progress)
        ]
        env.close()
        results[obj] = episodes
        solved = [e for e in episodes if e["success"]]
        lo, hi = wilson_interval(len(solved), len(episodes))
        mean_actions = np.mean([e["actions"] for e in solved]) if solved else float("nan")
        print(
            f"{obj}: {len(solved)} / {len(episodes)} solved ({100 * lo:.0f}-{100 * hi:.0f} %), "
            f"{mean_actions:.1f} actions when solved"
        )
        tasks, wins = Counter(e["shape"] for e in episodes), Counter(e["shape"] for e in solved)
        print("  " + ", ".join(f"{shape} {wins[shape]}/{n}" for shape, n in sorted(tasks.items())))
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        payload = summary(results, args.seed, args.links, args.image_size, args.bead_colors)
        args.output.write_text(json.dumps(payload, indent=2))
        print(f"written to {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
