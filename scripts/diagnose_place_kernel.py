"""What does each part of a checkpoint's heat maps contribute? Split them on a dataset split.

The place map is linear in the place kernel, so ``key star (crop + K_g - K_t)`` is exactly
``key star crop`` plus ``key star (K_g - K_t)``. For every frame of the split (the oracle's pick
given, as in training) this measures how much each of the two varies over the image (its
standard deviation across pixels: the part that can move the argmax), and the place error in
pixels with the whole kernel, the crop alone and the graph offset alone. For the masks it gives
the pick and place errors with and without M_t / M_g and how often the unmasked argmax lies
off the object (mask below 0.5). It tells whether the graph offset shapes the place map at all,
or whether the crop swamps it.

Example: ``python scripts/diagnose_place_kernel.py --policy.path
outputs/data_scaling/gt_keypoints/checkpoints/004000/pretrained_model --root
outputs/reproduce/dataset --repo-id local/graph_transporter_paper``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _errors(logits, target_rc) -> np.ndarray:
    from lerobot_graph_transporter.model.transporter import argmax_rc

    return (argmax_rc(logits) - target_rc).float().norm(dim=-1).cpu().numpy()


def frame_parts(policy, batch, mean_offset=None) -> tuple[dict[str, np.ndarray], object]:
    """Per-frame numbers for one preprocessed batch (see the module docstring), and the graph
    offsets. ``mean_offset`` (B, C, k, k), each frame's object's mean offset over the split,
    adds the place error with the offset replaced by that mean: if it equals the whole
    kernel's, the graph carries nothing frame-specific."""
    from lerobot_graph_transporter.model.transporter import crop_around, cross_correlate
    from lerobot_graph_transporter.modeling_graph_transporter import table_to_pixel_index

    net = policy.net
    current, goal, _, _ = policy._images(batch)
    height, width = current.shape[-2:]
    pick_rc = table_to_pixel_index(batch["action"][:, :2], height, width)
    place_rc = table_to_pixel_index(batch["action"][:, 2:], height, width)
    kp_current, kp_goal = policy._keypoints(batch, current, goal)
    pick_map, query, key = net.feature_maps(current, goal)
    crop = crop_around(query, pick_rc, net.crop_size)
    kernel = net.place_kernel(query, pick_rc, kp_current, kp_goal)
    offset = kernel - crop
    from_crop, from_offset = cross_correlate(key, crop), cross_correlate(key, offset)
    out = {
        "crop_norm": crop.flatten(1).norm(dim=1).numpy(),
        "offset_norm": offset.flatten(1).norm(dim=1).numpy(),
        "crop_map_std": from_crop.flatten(1).std(dim=1).numpy(),
        "offset_map_std": from_offset.flatten(1).std(dim=1).numpy(),
    }
    if net.use_masks:
        mask_t = net.mask(kp_current, height, width)
        mask_g = net.mask(kp_goal, height, width)
        whole, crop_only, offset_only = (
            (from_crop + from_offset) * mask_g,
            from_crop * mask_g,
            from_offset * mask_g,
        )
        out["pick_err"] = _errors(pick_map * mask_t, pick_rc)
        out["pick_err_unmasked"] = _errors(pick_map, pick_rc)
        out["place_err_unmasked"] = _errors(from_crop + from_offset, place_rc)
        flat_t = mask_t.flatten(1)
        out["pick_argmax_off_object_unmasked"] = (
            flat_t.gather(1, pick_map.flatten(1).argmax(1, keepdim=True))[:, 0] < 0.5
        ).numpy()
    else:
        mask_g = None
        whole, crop_only, offset_only = from_crop + from_offset, from_crop, from_offset
        out["pick_err"] = _errors(pick_map, pick_rc)
    if mean_offset is not None:
        varying = cross_correlate(key, offset - mean_offset)
        constant = from_crop + cross_correlate(key, mean_offset)
        out["offset_varying_norm"] = (offset - mean_offset).flatten(1).norm(dim=1).numpy()
        out["offset_varying_map_std"] = varying.flatten(1).std(dim=1).numpy()
        out["place_err_mean_offset"] = _errors(constant if mask_g is None else constant * mask_g, place_rc)
    out["place_err"] = _errors(whole, place_rc)
    out["place_err_crop_only"] = _errors(crop_only, place_rc)
    out["place_err_offset_only"] = _errors(offset_only, place_rc)
    return out, offset


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder")
    parser.add_argument("--root", required=True, help="dataset folder of graph-transporter generate")
    parser.add_argument("--repo-id", required=True, help="the dataset's repo id")
    parser.add_argument("--split", default="test", choices=["train", "val", "test"])
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--output", type=Path, default=None, help="write the per-object means as JSON")
    args = parser.parse_args()

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    from lerobot_graph_transporter.demonstrations.generate import VIDEO_BACKEND, load_sidecar
    from lerobot_graph_transporter.evaluation.imitation import load_policy

    sidecar = load_sidecar(Path(args.root))
    episodes = [e for e in sidecar["episodes"] if e["split"] == args.split]
    episode_object = {e["episode_index"]: e["object"] for e in episodes}
    if not episode_object:
        parser.error(f"{args.root} has no episodes in split {args.split!r}")
    policy, preprocessor, _ = load_policy(args.policy_path)
    dataset = LeRobotDataset(
        args.repo_id, root=args.root, episodes=sorted(episode_object), video_backend=VIDEO_BACKEND
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=False)
    rows: dict[str, dict[str, list]] = {}
    offset_sum: dict[str, torch.Tensor] = {}
    offset_count: dict[str, int] = {}
    # Two passes: the first finds each object's mean graph offset, the second uses it.
    for second_pass in (False, True):
        rows = {}
        with torch.no_grad():
            desc = f"place kernel parts ({args.split}, pass {int(second_pass) + 1} of 2)"
            for batch in tqdm(loader, desc=desc):
                objects = [episode_object[int(i)] for i in batch["episode_index"]]
                mean = None
                if second_pass and policy.net.use_offset:
                    mean = torch.stack([offset_sum[o] / offset_count[o] for o in objects])
                parts, offset = frame_parts(policy, preprocessor(dict(batch)), mean)
                for obj, frame_offset in zip(objects, offset, strict=True):
                    if second_pass:
                        break
                    offset_sum[obj] = offset_sum.get(obj, 0) + frame_offset
                    offset_count[obj] = offset_count.get(obj, 0) + 1
                for name, values in parts.items():
                    for obj, value in zip(objects, values, strict=True):
                        rows.setdefault(obj, {}).setdefault(name, []).append(float(value))
        if not policy.net.use_offset:
            break
    means = {obj: {k: float(np.mean(v)) for k, v in cols.items()} | {"frames": len(cols["place_err"])}
             for obj, cols in rows.items()}
    for obj, cols in means.items():
        print(f"## {obj} ({cols['frames']} frames)")
        for name, value in cols.items():
            if name != "frames":
                print(f"  {name:34s} {value:9.4f}")
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        record = {"policy": args.policy_path, "split": args.split, "means": means}
        args.output.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
