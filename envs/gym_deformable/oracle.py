"""Bead correspondence, the success metric and the paper's oracle (Algorithm 1).

Beads are indistinguishable in images, so a rope read backwards or a ring rotated by one bead
is the same configuration: distances are taken under the best index correspondence.
"""

from __future__ import annotations

import numpy as np

from gym_deformable.camera import SUCCESS_THRESHOLD_M


def candidate_correspondences(n: int, is_ring: bool) -> np.ndarray:
    """All index maps ``(k, n)`` to try: rope = identity and reversal; ring = every cyclic shift
    and every shift of the reversal (2n maps)."""
    idx = np.arange(n)
    if not is_ring:
        return np.stack([idx, idx[::-1]])
    shifts = np.arange(n)[:, None]
    forward = (idx[None, :] + shifts) % n
    backward = (shifts - idx[None, :]) % n
    return np.concatenate([forward, backward], axis=0)


def best_correspondence(current: np.ndarray, goal: np.ndarray, is_ring: bool) -> np.ndarray:
    """Index array ``perm`` such that ``current[perm[k]]`` corresponds to ``goal[k]`` and the
    mean distance ``|current[perm] - goal|`` is minimal (ties: the first candidate)."""
    current = np.asarray(current, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    if current.shape != goal.shape or current.ndim != 2:
        raise ValueError(f"shape mismatch: current {current.shape} vs goal {goal.shape}")
    cands = candidate_correspondences(current.shape[0], is_ring)
    errors = np.linalg.norm(current[cands] - goal[None], axis=-1).mean(axis=1)
    return cands[int(np.argmin(errors))]


def per_bead_errors(current: np.ndarray, goal: np.ndarray, is_ring: bool) -> np.ndarray:
    """Distances (metres) of each goal bead to its corresponding current bead."""
    perm = best_correspondence(current, goal, is_ring)
    return np.linalg.norm(np.asarray(current, dtype=np.float64)[perm] - goal, axis=-1)


def configuration_distance(current: np.ndarray, goal: np.ndarray, is_ring: bool) -> float:
    """Mean corresponding-bead distance in metres under the best correspondence."""
    return float(per_bead_errors(current, goal, is_ring).mean())


def is_success(current: np.ndarray, goal: np.ndarray, is_ring: bool) -> bool:
    """The paper's success test: mean distance below 10 of its pixels (1.644 cm)."""
    return configuration_distance(current, goal, is_ring) < SUCCESS_THRESHOLD_M


def oracle_action(current: np.ndarray, goal: np.ndarray, is_ring: bool) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1: under the best correspondence, pick the bead with the largest error at its
    actual position and place it exactly on its target. Returns ``(pick_xy, place_xy)``."""
    current = np.asarray(current, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    perm = best_correspondence(current, goal, is_ring)
    errors = np.linalg.norm(current[perm] - goal, axis=-1)
    k = int(np.argmax(errors))
    return current[perm[k]].copy(), goal[k].copy()
