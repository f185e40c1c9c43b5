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
import torch


def _errors(logits, target_rc) -> np.ndarray:
    from lerobot_graph_transporter.model.transporter import argmax_rc

    return (argmax_rc(logits) - target_rc).float().norm(dim=-1).cpu().numpy()


def frame_parts(policy, batch) -> tuple[dict[str, np.ndarray], dict]:
    """Per-frame numbers for one preprocessed batch (see the module docstring), and what
    ``mean_offset_parts`` needs once the split's mean offsets are known (no second pass)."""
    from lerobot_graph_transporter.model.transporter import crop_around, cross_correlate
    from lerobot_graph_transporter.modeling_graph_transporter import table_to_pixel_index

    net = policy.net
    current, goal, _, _ = policy._images(batch)
    height, width = current.shape[-2:]
    pick_rc = table_to_pixel_index(batch["action"][:, :2], height, width)
    place_rc = table_to_pixel_index(batch["action"][:, 2:], height, width)
    kp_current, kp_goal = policy._keypoints(batch, current, goal)
    pick_map, query, key = net.feature_maps(current, goal, policy._chain_maps(batch, current, goal))
    crop = crop_around(query, pick_rc, net.crop_size)
    offset = net.place_kernel(query, pick_rc, kp_current, kp_goal) - crop
    from_crop, from_offset = cross_correlate(key, crop), cross_correlate(key, offset)
    mask_g = net.mask(kp_goal, height, width) if net.use_masks else torch.ones_like(from_crop)
    out = {
        "crop_norm": crop.flatten(1).norm(dim=1).numpy(),
        "offset_norm": offset.flatten(1).norm(dim=1).numpy(),
        "crop_map_std": from_crop.flatten(1).std(dim=1).numpy(),
        "offset_map_std": from_offset.flatten(1).std(dim=1).numpy(),
        "pick_err": _errors(net.pick_logits(pick_map, kp_current), pick_rc),
        "place_err": _errors((from_crop + from_offset) * mask_g, place_rc),
        "place_err_crop_only": _errors(from_crop * mask_g, place_rc),
        "place_err_offset_only": _errors(from_offset * mask_g, place_rc),
    }
    if net.use_masks:
        out["pick_err_unmasked"] = _errors(pick_map, pick_rc)
        out["place_err_unmasked"] = _errors(from_crop + from_offset, place_rc)
        on_object = net.mask(kp_current, height, width).flatten(1)
        picked = pick_map.flatten(1).argmax(1, keepdim=True)
        out["pick_argmax_off_object_unmasked"] = (on_object.gather(1, picked)[:, 0] < 0.5).numpy()
    kept = {"key": key, "offset": offset, "from_crop": from_crop, "mask_g": mask_g, "place_rc": place_rc}
    return out, kept


def mean_offset_parts(kept: dict, mean_offset) -> dict[str, np.ndarray]:
    """With ``mean_offset`` (B, C, k, k), each frame's object's mean offset over the split, in
    place of the frame's own: if the place error stays the same, the graph carries nothing
    frame-specific."""
    from lerobot_graph_transporter.model.transporter import cross_correlate

    varying = kept["offset"] - mean_offset
    constant = kept["from_crop"] + cross_correlate(kept["key"], mean_offset)
    return {
        "offset_varying_norm": varying.flatten(1).norm(dim=1).numpy(),
        "offset_varying_map_std": cross_correlate(kept["key"], varying).flatten(1).std(dim=1).numpy(),
        "place_err_mean_offset": _errors(constant * kept["mask_g"], kept["place_rc"]),
    }


def _append(rows: dict[str, dict[str, list]], objects: list[str], parts: dict[str, np.ndarray]) -> None:
    for name, values in parts.items():
        for obj, value in zip(objects, values, strict=True):
            rows.setdefault(obj, {}).setdefault(name, []).append(float(value))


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
    kept_batches: list[tuple[list[str], dict]] = []
    with torch.no_grad():
        for batch in tqdm(loader, desc=f"place kernel parts ({args.split})"):
            objects = [episode_object[int(i)] for i in batch["episode_index"]]
            parts, kept = frame_parts(policy, preprocessor(dict(batch)))
            kept_batches.append((objects, kept))
            _append(rows, objects, parts)
        if policy.net.use_offset:  # the baseline and the offset ablation have no offset to average
            offsets = {}
            for objects, kept in kept_batches:
                for obj, offset in zip(objects, kept["offset"], strict=True):
                    offsets.setdefault(obj, []).append(offset)
            mean = {obj: torch.stack(frames).mean(dim=0) for obj, frames in offsets.items()}
            for objects, kept in kept_batches:
                _append(rows, objects, mean_offset_parts(kept, torch.stack([mean[o] for o in objects])))
    means = {
        obj: {k: float(np.mean(v)) for k, v in cols.items()} | {"frames": len(cols["place_err"])}
        for obj, cols in rows.items()
    }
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
