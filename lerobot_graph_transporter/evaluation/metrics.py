"""The paper's metrics: imitation error (its equations 1 and 2) and success-rate intervals."""

from __future__ import annotations

import math

import numpy as np


def imitation_error(predicted_rc: np.ndarray, oracle_rc: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixel distance between predicted and oracle points over the image diagonal, per sample.

    ``e = ||p - o|| / sqrt(w^2 + h^2)``; inputs are ``(N, 2)`` pixel coordinates.
    """
    predicted_rc = np.asarray(predicted_rc, dtype=np.float64)
    oracle_rc = np.asarray(oracle_rc, dtype=np.float64)
    if predicted_rc.shape != oracle_rc.shape or predicted_rc.shape[-1] != 2:
        raise ValueError(f"expected two (N, 2) arrays, got {predicted_rc.shape} and {oracle_rc.shape}")
    return np.linalg.norm(predicted_rc - oracle_rc, axis=-1) / math.hypot(height, width)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion (sensible at 0 % and 100 %)."""
    if n <= 0:
        raise ValueError("n must be positive")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def keypoint_coverage(keypoints_rc: np.ndarray, beads_rc: np.ndarray, radius: float) -> tuple[float, float]:
    """How well keypoints sit on the object: (bead coverage, keypoint precision) in [0, 1].

    Bead coverage is the share of beads within ``radius`` pixels of some keypoint (does the mask
    reveal the whole object?); precision is the share of keypoints within ``radius`` of some bead
    (do keypoints land on the object at all?). Inputs are ``(K, 2)`` and ``(N, 2)`` pixels.
    """
    keypoints_rc = np.asarray(keypoints_rc, dtype=np.float64)
    beads_rc = np.asarray(beads_rc, dtype=np.float64)
    if keypoints_rc.ndim != 2 or beads_rc.ndim != 2 or keypoints_rc.shape[1] != 2 or beads_rc.shape[1] != 2:
        raise ValueError(f"expected (K, 2) and (N, 2) arrays, got {keypoints_rc.shape} and {beads_rc.shape}")
    if not len(keypoints_rc) or not len(beads_rc):
        raise ValueError("need at least one keypoint and one bead")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    dist = np.linalg.norm(beads_rc[:, None, :] - keypoints_rc[None, :, :], axis=-1)
    return float((dist.min(axis=1) <= radius).mean()), float((dist.min(axis=0) <= radius).mean())
