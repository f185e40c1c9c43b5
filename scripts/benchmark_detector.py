"""Keypoint quality of a detector against the simulator's beads (docs/benchmarks.md section 4).

Usage: python scripts/benchmark_detector.py --root DATASET --repo-id ID [--split val] SOURCE...
where each SOURCE is a checkpoint folder (its detector) or a ``.safetensors`` file written by
``graph-transporter pretrain-detector`` / ``export-detector``. Prints a markdown table of bead
coverage and keypoint precision (``keypoint_pretraining.detector_coverage``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from safetensors.torch import load_file

from lerobot_graph_transporter.demonstrations.generate import episodes_of
from lerobot_graph_transporter.keypoint_pretraining import detector_coverage, load_frames
from lerobot_graph_transporter.model.keypoints import KeypointDetector
from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy


def load(source: Path, num_keypoints: int, width: int, mask_std: float) -> KeypointDetector:
    if source.is_dir():
        detector = GraphTransporterPolicy.from_pretrained(source).detector
        if detector is None:
            raise ValueError(f"{source} has no learned keypoint detector")
        return detector
    detector = KeypointDetector(num_keypoints, 3, width, 1.0 / mask_std)
    detector.load_state_dict(load_file(str(source)))
    return detector


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("sources", nargs="+", type=Path, help="checkpoint folders or .safetensors files")
    parser.add_argument("--root", type=Path, required=True, help="dataset folder")
    parser.add_argument("--repo-id", required=True, help="dataset repo id")
    parser.add_argument("--split", default="val", choices=["train", "val", "test"])
    parser.add_argument("--num-keypoints", type=int, default=16, help="for .safetensors sources")
    parser.add_argument("--width", type=int, default=32, help="for .safetensors sources")
    parser.add_argument("--mask-std", type=float, default=0.1, help="for .safetensors sources")
    args = parser.parse_args()
    frames = load_frames(args.root, args.repo_id, episodes_of(args.root, args.split))
    print(f"| detector | frames ({args.split}) | bead coverage | keypoint precision |\n|---|---|---|---|")
    for source in args.sources:
        q = detector_coverage(load(source, args.num_keypoints, args.width, args.mask_std), frames)
        print(
            f"| {source} | {len(frames.images)} | {100 * q['bead_coverage']:.0f} % | "
            f"{100 * q['keypoint_precision']:.0f} % |"
        )


if __name__ == "__main__":
    main()
