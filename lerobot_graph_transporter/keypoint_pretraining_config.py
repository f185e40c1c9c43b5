"""Settings of one keypoint-detector pretraining run (``keypoint_pretraining``), apart from the
training itself so that ``graph-transporter pretrain-detector --help`` shows their defaults without
importing torch (as LeRobot keeps a policy's config apart from its model)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DetectorTraining:
    """Settings of one pretraining run; the detector fields must match the policy's config
    (``num_keypoints``, ``detector_width``, ``mask_std``) for ``--policy.detector_path``."""

    steps: int = 1500
    batch_size: int = 8
    lr: float = 1e-3
    seed: int = 0
    num_keypoints: int = 16
    width: int = 32
    mask_std: float = 0.1
    checkpoint_every: int = 250

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "num_keypoints", "width", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not self.mask_std > 0:
            raise ValueError(f"mask_std must be > 0, got {self.mask_std}")
