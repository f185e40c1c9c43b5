"""Fixed-length ``environment_state`` vector, so rope and ring episodes share one dataset.

Layout (float32, length ``ENV_STATE_DIM`` = 2 + 4 * MAX_BEADS = 130)::

    [n_beads, is_ring, current xy (MAX_BEADS x 2, zero padded),
     goal xy (MAX_BEADS x 2, zero padded)]

Only this module packs and unpacks it (docs/design.md).
"""

from __future__ import annotations

import numpy as np

MAX_BEADS: int = 32
ENV_STATE_DIM: int = 2 + 4 * MAX_BEADS


def pack_environment_state(current_xy: np.ndarray, goal_xy: np.ndarray, is_ring: bool) -> np.ndarray:
    """Pack current and goal bead xy (metres, ``(n, 2)`` each) into the float32 (130,) vector."""
    current_xy = np.asarray(current_xy, dtype=np.float64)
    goal_xy = np.asarray(goal_xy, dtype=np.float64)
    if current_xy.ndim != 2 or current_xy.shape[1] != 2 or current_xy.shape != goal_xy.shape:
        raise ValueError(
            f"current_xy and goal_xy must both have shape (n, 2); got {current_xy.shape} and {goal_xy.shape}"
        )
    n = current_xy.shape[0]
    if not 1 <= n <= MAX_BEADS:
        raise ValueError(f"number of beads must be in [1, {MAX_BEADS}], got {n}")
    vec = np.zeros(ENV_STATE_DIM, dtype=np.float32)
    vec[0] = n
    vec[1] = 1.0 if is_ring else 0.0
    vec[2 : 2 + 2 * n] = current_xy.reshape(-1)
    off = 2 + 2 * MAX_BEADS
    vec[off : off + 2 * n] = goal_xy.reshape(-1)
    return vec


def unpack_environment_state(vec: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Inverse of :func:`pack_environment_state` for one vector: ``(current (n,2), goal (n,2),
    is_ring)``. Accepts anything array-like with 130 elements (e.g. a dataset row)."""
    vec = np.asarray(vec, dtype=np.float64).reshape(-1)
    if vec.shape[0] != ENV_STATE_DIM:
        raise ValueError(f"environment_state must have {ENV_STATE_DIM} values, got {vec.shape[0]}")
    n = int(round(vec[0]))
    if not 1 <= n <= MAX_BEADS:
        raise ValueError(f"corrupt environment_state: n_beads = {vec[0]}")
    is_ring = bool(vec[1] > 0.5)
    current = vec[2 : 2 + 2 * n].reshape(n, 2).copy()
    off = 2 + 2 * MAX_BEADS
    goal = vec[off : off + 2 * n].reshape(n, 2).copy()
    return current, goal, is_ring
