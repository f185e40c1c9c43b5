"""A short digest of what this install's physics does with one seeded task.

The rope is chaotic under pick-and-place: another build of pybullet or numpy changes the last bits
of a step, and a few actions later a different episode (docs/design.md, "Reproducible across
installs"). Per-task results are comparable one by one only when made by the same simulation, so
evaluations record this digest and ``graph-transporter compare`` checks it.
"""

from __future__ import annotations

import hashlib
from functools import cache

import numpy as np

FINGERPRINT_SEED: int = 0


def _digest() -> str:
    from gym_deformable.env import DeformableEnv

    env = DeformableEnv("rope", obs_type="state")
    try:
        env.reset(seed=FINGERPRINT_SEED)
        env.step(env.oracle_action())
        beads = np.ascontiguousarray(env.bead_positions(), dtype=np.float64)
    finally:
        env.close()
    return hashlib.sha256(beads.tobytes()).hexdigest()[:16]


@cache
def simulation_fingerprint() -> str:
    """16 hex digits of the bead positions after the rope task of ``FINGERPRINT_SEED`` and one
    oracle action (about a second, once per process): equal on two installs when their physics
    agree to the last bit on it."""
    return _digest()
