"""Pretraining the keypoint detector on its own, before the policy (the reproduction's default).

Why separately: trained inside ``lerobot-train`` the detector shares the policy's optimizer, its
cosine schedule (which LeRobot squeezes into the run's length) and its gradient clipping, and
after 1,600 steps its keypoints covered only 56 % of the beads (31 % of keypoints on the
object). Alone, with its own learning rate, 600 steps (2 min) reach 84 % / 91 %
(docs/benchmarks.md). A frozen detector also makes each policy step about 250 ms cheaper.

The objective is the one the policy trains jointly with (Kulkarni et al.): reconstruct the next
frame of an episode from the current one. Frames are decoded once into memory (uint8), which is
small at 128 px (5,000 frames: 250 MB) and much faster than decoding images every step.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from gym_deformable import camera
from gym_deformable.state import unpack_environment_state

from lerobot_graph_transporter.demonstrations.generate import VIDEO_BACKEND, dataset_digest, episodes_of
from lerobot_graph_transporter.evaluation.metrics import keypoint_coverage
from lerobot_graph_transporter.keypoint_pretraining_config import DetectorTraining
from lerobot_graph_transporter.model.keypoints import KeypointDetector, keypoints_to_pixels

__all__ = ["DetectorTraining", "detector_coverage", "load_frames", "pretrain_detector", "save_detector"]

IMAGE_KEY = "observation.images.top"
STATE_KEY = "observation.environment_state"


@dataclass
class Frames:
    """Decoded frames of some episodes: images (N, 3, H, W) uint8, bead states, next-frame pairs."""

    images: torch.Tensor
    states: np.ndarray
    source: np.ndarray  # frame indices that have a next frame in the same episode
    target: np.ndarray  # ... and that next frame


def load_frames(root: Path, repo_id: str, episodes: list[int], progress: bool = True) -> Frames:
    """Decode every frame of ``episodes`` once, through LeRobotDataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    if not episodes:
        raise ValueError(f"{root}: no episodes to load")
    dataset = LeRobotDataset(repo_id, root=root, episodes=sorted(episodes), video_backend=VIDEO_BACKEND)
    images, states, episode = [], [], []
    for i in tqdm(range(len(dataset)), desc="decoding frames", disable=not progress):
        item = dataset[i]
        images.append((item[IMAGE_KEY] * 255).round().to(torch.uint8))
        states.append(item[STATE_KEY].numpy())
        episode.append(int(item["episode_index"]))
    ep = np.asarray(episode)
    same = np.flatnonzero(ep[1:] == ep[:-1])
    if not len(same):
        raise ValueError(f"{root}: no episode has two frames; cannot learn from next frames")
    return Frames(torch.stack(images), np.stack(states), same, same + 1)


def _as_float(images: torch.Tensor, device: torch.device | str = "cpu") -> torch.Tensor:
    return images.to(device).float() / 255.0


@torch.no_grad()
def detector_coverage(
    detector: KeypointDetector, frames: Frames, radius_px: float | None = None, batch_size: int = 64
) -> dict[str, float]:
    """Mean bead coverage and keypoint precision (see ``keypoint_coverage``) over ``frames``.

    The default radius is one mask standard deviation in pixels (6.4 px at 128 px)."""
    was_training = detector.training
    detector.eval()
    device = next(detector.parameters()).device
    height, width = frames.images.shape[-2:]
    radius = radius_px or detector.inv_std**-1 * height / 2
    covered, precise = [], []
    for start in range(0, len(frames.images), batch_size):
        chunk = _as_float(frames.images[start : start + batch_size], device)
        pixels = keypoints_to_pixels(detector.keypoints(chunk), height, width).cpu().numpy()
        for kp, state in zip(pixels, frames.states[start : start + batch_size], strict=True):
            beads, _, _ = unpack_environment_state(state)
            c, p = keypoint_coverage(kp, camera.table_to_pixel(beads, image_size=height), radius)
            covered.append(c)
            precise.append(p)
    detector.train(was_training)
    return {"bead_coverage": float(np.mean(covered)), "keypoint_precision": float(np.mean(precise))}


def save_detector(detector: KeypointDetector, path: Path) -> None:
    """The ``.safetensors`` file ``--policy.detector_path`` reads."""
    from safetensors.torch import save_file

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().cpu().contiguous() for k, v in detector.state_dict().items()}, str(path))


def report_path(output: Path) -> Path:
    """The .json report beside a pretrained detector: its settings, loss and val coverage."""
    return output.with_name(output.name + ".json")


def _state_path(output: Path) -> Path:
    return output.with_name(output.name + ".partial.pt")


def _finished_report(output: Path, report_file: Path, root: Path, settings: DetectorTraining) -> dict:
    """The report of the detector at ``output`` when it was pretrained with ``settings`` on ``root``;
    a detector of other settings or data is refused rather than handed on as if it were this one."""
    report = json.loads(report_file.read_text())
    recorded = {**asdict(DetectorTraining()), **report.get("settings", {})}  # older reports: defaults
    asked = asdict(settings)
    differences = [f"{k} {recorded[k]} (asked: {v})" for k, v in asked.items() if recorded.get(k) != v]
    trained_on = report.get("dataset", {})  # its tasks, not where it lies: a moved folder is the same
    if trained_on.get("digest") is not None and trained_on["digest"] != dataset_digest(root):
        differences.append(f"dataset {trained_on.get('root')} (asked: {root}, other tasks)")
    if differences:
        raise ValueError(
            f"{output} is a detector pretrained with other settings: {', '.join(differences)}; pretrain "
            f"into another file, or delete it and {report_file.name} to pretrain it again"
        )
    return report


def pretrain_detector(
    root: Path,
    repo_id: str,
    output: Path,
    settings: DetectorTraining = DetectorTraining(),
    progress: bool = True,
    device: str = "cpu",
) -> dict:
    """Train a ``KeypointDetector`` on the train split; write ``output`` (.safetensors) and
    ``output`` + ``.json`` (settings, loss, coverage on the val split). Resumable: a partial
    state is saved every ``checkpoint_every`` steps and picked up by the same call (on any
    ``device``: a run may go on on another)."""
    from tqdm.auto import tqdm

    root, output = Path(root), Path(output)
    if output.suffix != ".safetensors":
        raise ValueError(f"--output must end in .safetensors, got {output}")
    report_file = report_path(output)
    if output.exists() and report_file.exists():  # done: the same run again reads its report
        return _finished_report(output, report_file, root, settings)
    torch.manual_seed(settings.seed)
    detector = KeypointDetector(settings.num_keypoints, 3, settings.width, 1.0 / settings.mask_std).to(device)
    optimizer = torch.optim.Adam(detector.parameters(), lr=settings.lr)
    rng = np.random.default_rng(settings.seed)
    step, elapsed, loss_trace, running = 0, 0.0, [], None
    state_path = _state_path(output)
    if state_path.exists():
        state = torch.load(state_path, weights_only=False, map_location="cpu")
        if state["settings"] != asdict(settings):
            raise ValueError(
                f"{state_path} was written with other settings {state['settings']}; delete it or "
                "rerun with the same options"
            )
        detector.load_state_dict(state["detector"])
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        step, elapsed, loss_trace = state["step"], state["elapsed"], state["loss_trace"]
        running = state.get("running")  # the loss's moving average goes on where it was

    train = load_frames(root, repo_id, episodes_of(root, "train"), progress)
    output.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=settings.steps, initial=step, desc="detector", disable=not progress)
    t0 = time.perf_counter()
    while step < settings.steps:
        pick = rng.integers(len(train.source), size=settings.batch_size)
        source = _as_float(train.images[train.source[pick]], device)
        target = _as_float(train.images[train.target[pick]], device)
        loss = detector.reconstruction_loss(source, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        running = loss.item() if running is None else 0.95 * running + 0.05 * loss.item()
        bar.update(1)
        bar.set_postfix(loss=f"{running:.5f}")
        if step % 50 == 0 or step == settings.steps:
            loss_trace.append([step, running])
        if step % settings.checkpoint_every == 0 and step < settings.steps:
            torch.save(
                {
                    "settings": asdict(settings),
                    "detector": detector.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "step": step,
                    "elapsed": elapsed + time.perf_counter() - t0,
                    "loss_trace": loss_trace,
                    "running": running,
                },
                state_path.with_suffix(".tmp"),
            )
            state_path.with_suffix(".tmp").replace(state_path)
    bar.close()
    elapsed += time.perf_counter() - t0

    val_episodes = episodes_of(root, "val") or episodes_of(root, "train")
    quality = detector_coverage(detector, load_frames(root, repo_id, val_episodes, progress))
    save_detector(detector, output)
    report = {
        "settings": asdict(settings),
        "dataset": {
            "root": str(root),
            "repo_id": repo_id,
            "digest": dataset_digest(root),
            "train_pairs": int(len(train.source)),
        },
        "train_seconds": round(elapsed, 1),
        "final_loss": running,
        "loss_trace": loss_trace,
        "val": quality,
        "policy_flags": [
            f"--policy.detector_path={output}",
            "--policy.train_detector=false",
            f"--policy.num_keypoints={settings.num_keypoints}",
            f"--policy.detector_width={settings.width}",
            f"--policy.mask_std={settings.mask_std}",
        ],
    }
    report_file.write_text(json.dumps(report, indent=2))
    state_path.unlink(missing_ok=True)
    return report
