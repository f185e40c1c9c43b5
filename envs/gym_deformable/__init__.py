"""Gymnasium PyBullet envs for goal-conditioned rope / rope-ring rearrangement.

Registers ``gym_deformable/Rope-v0`` and ``gym_deformable/RopeRing-v0`` (20 actions per
episode, as in the paper's evaluation).
"""

from gymnasium.envs.registration import register

from gym_deformable.camera import (
    IMAGE_SIZE,
    METERS_PER_PIXEL,
    SUCCESS_THRESHOLD_M,
    WORKSPACE_BOUNDS,
    pixel_to_table,
    table_to_pixel,
)
from gym_deformable.state import (
    ENV_STATE_DIM,
    MAX_BEADS,
    pack_environment_state,
    unpack_environment_state,
)

__version__ = "0.1.0"
MAX_EPISODE_STEPS: int = 20

register(
    id="gym_deformable/Rope-v0",
    entry_point="gym_deformable.env:DeformableEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"object": "rope"},
)
register(
    id="gym_deformable/RopeRing-v0",
    entry_point="gym_deformable.env:DeformableEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"object": "ring"},
)

__all__ = [
    "ENV_STATE_DIM",
    "IMAGE_SIZE",
    "MAX_BEADS",
    "MAX_EPISODE_STEPS",
    "METERS_PER_PIXEL",
    "SUCCESS_THRESHOLD_M",
    "WORKSPACE_BOUNDS",
    "pack_environment_state",
    "pixel_to_table",
    "table_to_pixel",
    "unpack_environment_state",
]
