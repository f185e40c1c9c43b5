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
