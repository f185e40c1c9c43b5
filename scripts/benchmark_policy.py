"""Policy speed and size: parameters, training samples/s, select_action latency, peak memory.

Usage: python scripts/benchmark_policy.py [--batch-size 8] [--steps 10] [--device cpu]
Prints a markdown table for docs/benchmarks.md. Inputs are random images of the env's size, so
the numbers measure compute only (data loading is measured by lerobot-train's data_s).
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch
from gym_deformable import camera
from gym_deformable.state import ENV_STATE_DIM, pack_environment_state
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy


def make_policy(device: str, **overrides) -> GraphTransporterPolicy:
    size = camera.IMAGE_SIZE
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))
    cfg = GraphTransporterConfig(
        input_features={
            "observation.images.top": image,
            "observation.images.goal": image,
            "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(4,))},
        device=device,
        **overrides,
    )
    return GraphTransporterPolicy(cfg).to(device)


def batch(n: int, two_steps: bool, device: str) -> dict[str, torch.Tensor]:
    size = camera.IMAGE_SIZE
    shape = (n, 2, 3, size, size) if two_steps else (n, 3, size, size)
    lo, hi = camera.WORKSPACE_BOUNDS[:, 0], camera.WORKSPACE_BOUNDS[:, 1]
    u = torch.rand(n, 4)
    action = torch.stack(
        [
            lo[0] + u[:, 0] * (hi[0] - lo[0]),
            lo[1] + u[:, 1] * (hi[1] - lo[1]),
            lo[0] + u[:, 2] * (hi[0] - lo[0]),
            lo[1] + u[:, 3] * (hi[1] - lo[1]),
        ],
        1,
    )
    b = {
        "observation.images.top": torch.rand(shape),
        "observation.images.goal": torch.rand(shape),
        "observation.environment_state": torch.from_numpy(
            pack_environment_state(np.zeros((24, 2)) + lo, np.zeros((24, 2)) + hi, False)
        ).expand(n, -1),
        "action": action.float(),
    }
    if two_steps:
        b["observation.images.top_is_pad"] = torch.zeros(n, 2, dtype=torch.bool)
    return {k: v.to(device) for k, v in b.items()}


def measure(name: str, device: str, batch_size: int, steps: int, **overrides) -> dict:
    torch.manual_seed(0)
    policy = make_policy(device, **overrides)
    params = sum(p.numel() for p in policy.parameters())
    opt = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    two = policy.config.observation_delta_indices is not None
    b = batch(batch_size, two, device)
    for i in range(steps + 2):  # 2 warm-up steps
        if i == 2:
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            start = time.perf_counter()
        loss, _ = policy.forward(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    train_s = (time.perf_counter() - start) / steps
    single = batch(1, False, device)
    policy.eval()
    with torch.no_grad():
        for _ in range(3):
            policy.select_action(single)
        start = time.perf_counter()
        n = 20
        for _ in range(n):
            policy.select_action(single)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    latency = (time.perf_counter() - start) / n
    return {
        "model": name,
        "params": params,
        "train_step_s": train_s,
        "samples_per_s": batch_size / train_s,
        "select_action_ms": 1000 * latency,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = [
        measure("Graph-Transporter (learned keypoints)", args.device, args.batch_size, args.steps),
        measure(
            "Graph-Transporter (pretrained detector, frozen)",
            args.device,
            args.batch_size,
            args.steps,
            train_detector=False,
        ),
        measure(
            "Graph-Transporter (ground-truth keypoints)",
            args.device,
            args.batch_size,
            args.steps,
            keypoint_source="ground_truth",
        ),
        measure("Transporter without graph", args.device, args.batch_size, args.steps, use_graph=False),
        # Training is the same; only select_action runs the model once per symmetry.
        measure(
            "Graph-Transporter (frozen detector), test_time_augmentation=dihedral",
            args.device,
            args.batch_size,
            args.steps,
            train_detector=False,
            test_time_augmentation="dihedral",
        ),
        measure(
            "Transporter without graph, test_time_augmentation=dihedral",
            args.device,
            args.batch_size,
            args.steps,
            use_graph=False,
            test_time_augmentation="dihedral",
        ),
    ]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"device {args.device}, batch {args.batch_size}, torch threads {torch.get_num_threads()}, "
        f"image {camera.IMAGE_SIZE}x{camera.IMAGE_SIZE}\n"
    )
    print("| model | parameters | train step (s) | samples/s | select_action (ms, batch 1) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['params'] / 1e6:.2f} M | {r['train_step_s']:.3f} | "
            f"{r['samples_per_s']:.1f} | {r['select_action_ms']:.0f} |"
        )
    print(f"\npeak resident memory of this process: {peak_mb:.0f} MB")
    if args.device.startswith("cuda"):
        print(f"peak CUDA memory: {torch.cuda.max_memory_allocated() / 2**20:.0f} MB")


if __name__ == "__main__":
    main()
