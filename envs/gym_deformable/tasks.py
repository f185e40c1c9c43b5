"""Goal shapes and initial crumpling plans (pure numpy; the env simulates them).

Goal templates follow the authors' task set: rope line, L, V, N and a random crumpled rope;
ring circle, square, moved (circle displaced) and a random ring. Each template is placed at a
rotation ``k * pi / 16`` and a position fully inside the workspace with a margin. Beads are
spaced at the chain's rest length so the templates are physically consistent; "random" shapes
and the initial configurations are made by *simulated* random pick-and-places (the env runs
them), so they are always physically valid.

All randomness comes from the ``np.random.Generator`` passed in (the env's ``np_random``), so a
seed fixes the task.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gym_deformable.camera import WORKSPACE_BOUNDS

ROPE_BEADS: int = 24
RING_BEADS: int = 32
RING_RADIUS: float = 0.075
BEAD_SPACING: float = 2.0 * RING_RADIUS * np.sin(np.pi / RING_BEADS)
"""Rest distance between consecutive bead centres (14.7 mm, the ring's chord; rope too)."""

ROPE_SHAPES: tuple[str, ...] = ("line", "L", "V", "N", "random")
RING_SHAPES: tuple[str, ...] = ("circle", "square", "moved", "random")
GOAL_MARGIN: float = 0.04
"""Minimum distance (metres) between any goal bead and the workspace border."""
PERTURB_MARGIN: float = 0.03
"""Random pick-place targets stay this far inside the workspace."""


@dataclass
class TaskPlan:
    """What the env must simulate for one task.

    ``goal_template``: bead xy to place before settling the goal. ``goal_perturbations``:
    random pick-places applied to it to make "random" goals. ``start_offset``: xy shift of the
    settled goal that starts the initial configuration (the "moved" ring task).
    ``n_perturbations``: random pick-places that crumple the start into the initial state.
    """

    shape: str
    goal_template: np.ndarray
    goal_perturbations: int
    start_offset: np.ndarray
    n_perturbations: int


def _walk_polyline(vertices: np.ndarray, n: int, spacing: float, closed: bool = False) -> np.ndarray:
    """Place ``n`` points along a polyline so that consecutive points are ``spacing`` apart in a
    straight line (chord), which is what the bead constraints enforce."""
    verts = np.asarray(vertices, dtype=np.float64)
    if closed:
        verts = np.vstack([verts, verts[:1]])
    seg = np.diff(verts, axis=0)
    seglen = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    ts = np.linspace(0.0, cum[-1], int(cum[-1] / 2.5e-4) + 2)
    k = np.clip(np.searchsorted(cum, ts, side="right") - 1, 0, len(seg) - 1)
    dense = verts[k] + seg[k] * ((ts - cum[k]) / np.maximum(seglen[k], 1e-12))[:, None]
    pts = [dense[0]]
    i = 0
    while len(pts) < n:
        d = np.linalg.norm(dense[i:] - pts[-1], axis=1)
        hit = np.nonzero(d >= spacing)[0]
        if hit.size == 0:
            raise ValueError("polyline too short for the requested number of beads")
        j = i + int(hit[0])
        # Linear refinement between the last sample inside and the first outside the circle.
        a, b = dense[j - 1], dense[j]
        da, db = np.linalg.norm(a - pts[-1]), np.linalg.norm(b - pts[-1])
        t = (spacing - da) / max(db - da, 1e-12)
        pts.append(a + t * (b - a))
        i = j
    return np.asarray(pts)


def rope_template(shape: str, n: int = ROPE_BEADS, spacing: float = BEAD_SPACING) -> np.ndarray:
    """Rope goal template ``(n, 2)`` centred at the origin, unrotated."""
    length = (n - 1) * spacing
    if shape in ("line", "random"):
        xs = (np.arange(n) - (n - 1) / 2) * spacing
        return np.stack([xs, np.zeros(n)], axis=1)
    extra = 4 * spacing  # slack so the walk never runs off the polyline end
    if shape == "L":
        a = 0.55 * length
        verts = np.array([[0.0, a], [0.0, 0.0], [length - a + extra, 0.0]])
    elif shape == "V":
        half = 0.5 * length
        ang = np.deg2rad(30.0)  # 60 degree opening
        d1 = np.array([np.sin(ang), np.cos(ang)])
        d2 = np.array([-np.sin(ang), np.cos(ang)])
        verts = np.array([half * d2, [0.0, 0.0], (half + extra) * d1])
    elif shape == "N":
        seg = length / 3.2
        w = 0.6 * seg
        verts = np.array([[0.0, 0.0], [0.0, seg], [w, 0.0], [w, seg + extra]])
    else:
        raise ValueError(f"unknown rope shape {shape!r}; expected one of {ROPE_SHAPES}")
    pts = _walk_polyline(verts, n, spacing)
    return pts - pts.mean(axis=0)


def ring_template(shape: str, n: int = RING_BEADS, radius: float = RING_RADIUS) -> np.ndarray:
    """Ring goal template ``(n, 2)`` centred at the origin, unrotated; consecutive beads (and
    the last-first pair) are one chord ``BEAD_SPACING`` apart."""
    if shape in ("circle", "moved", "random"):
        ang = 2.0 * np.pi * np.arange(n) / n
        return radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    if shape == "square":
        if n % 4:
            raise ValueError("square ring needs a multiple of 4 beads")
        spacing = 2.0 * radius * np.sin(np.pi / n)
        per_side = n // 4
        side = per_side * spacing
        corners = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=np.float64)
        pts = []
        for c in range(4):
            a, b = corners[c], corners[(c + 1) % 4]
            for k in range(per_side):
                pts.append(a + (b - a) * k / per_side)
        pts = np.asarray(pts)
        return pts - pts.mean(axis=0)
    raise ValueError(f"unknown ring shape {shape!r}; expected one of {RING_SHAPES}")


def rotate(xy: np.ndarray, angle: float) -> np.ndarray:
    """Rotate ``(n, 2)`` points about the origin by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.asarray(xy) @ np.array([[c, s], [-s, c]])


def inside_workspace(xy: np.ndarray, margin: float = 0.0) -> bool:
    """True when every point lies inside the workspace shrunk by ``margin`` metres."""
    xy = np.asarray(xy)
    lo = WORKSPACE_BOUNDS[:, 0] + margin
    hi = WORKSPACE_BOUNDS[:, 1] - margin
    return bool(np.all(xy >= lo) and np.all(xy <= hi))


def place_randomly(rng: np.random.Generator, template: np.ndarray, margin: float) -> np.ndarray:
    """Rotate by ``k * pi / 16`` (as the authors' code) and translate uniformly so that the
    whole shape is inside the workspace with ``margin``."""
    for _ in range(100):
        shape = rotate(template, float(rng.integers(0, 32)) * np.pi / 16.0)
        lo = WORKSPACE_BOUNDS[:, 0] + margin - shape.min(axis=0)
        hi = WORKSPACE_BOUNDS[:, 1] - margin - shape.max(axis=0)
        if np.all(hi >= lo):
            return shape + rng.uniform(lo, hi)
    raise RuntimeError("template does not fit in the workspace")


def goal_shapes_for(is_ring: bool, shapes: Sequence[str] | None = None) -> tuple[str, ...]:
    """The goal shapes tasks are drawn from: all of the object's (the paper's mix, the default)
    or the subset ``shapes``, in the object's own order so that a subset's draws do not depend on
    how it was spelled. Raises ``ValueError`` on a shape the object does not have."""
    own = RING_SHAPES if is_ring else ROPE_SHAPES
    if shapes is None:
        return own
    if isinstance(shapes, str):  # one name, not a sequence of letters
        shapes = (shapes,)
    unknown = sorted(set(shapes) - set(own))
    if unknown or not shapes:
        name = "rope ring" if is_ring else "rope"
        raise ValueError(f"goal shapes must be a non-empty subset of the {name}'s {own}, got {tuple(shapes)}")
    return tuple(s for s in own if s in shapes)


def sample_task(rng: np.random.Generator, is_ring: bool, shapes: Sequence[str] | None = None) -> TaskPlan:
    """Draw one task: goal shape, pose, and how much to crumple the start.

    The perturbation counts were tuned so the oracle's sequence lengths are mostly 4-19
    actions, as in the paper's dataset, while it still solves >= 98 % within 20 actions.
    ``shapes`` restricts the goal shape (``goal_shapes_for``); with all of them the draws are
    those of the default.
    """
    shapes = goal_shapes_for(is_ring, shapes)
    shape = str(shapes[int(rng.integers(len(shapes)))])
    template = ring_template(shape) if is_ring else rope_template(shape)
    goal = place_randomly(rng, template, GOAL_MARGIN + (0.03 if shape == "random" else 0.0))
    goal_perturbations = int(rng.integers(1, 4)) if shape == "random" else 0
    offset = np.zeros(2)
    n_pert = int(rng.integers(N_PERTURB_RANGE[0], N_PERTURB_RANGE[1] + 1))
    if shape == "moved":
        ang = rng.uniform(0.0, 2.0 * np.pi)
        offset = rng.uniform(*MOVE_OFFSET_RANGE) * np.array([np.cos(ang), np.sin(ang)])
        n_pert = max(1, n_pert // 2)
    return TaskPlan(shape, goal, goal_perturbations, offset, n_pert)


N_PERTURB_RANGE: tuple[int, int] = (6, 16)
"""Inclusive range of random pick-places that crumple the start configuration."""
MOVE_OFFSET_RANGE: tuple[float, float] = (0.04, 0.08)
"""Displacement (metres) of the start circle in the "moved" ring task."""
PERTURB_DISTANCE_RANGE: tuple[float, float] = (0.03, 0.08)
"""Length (metres) of one random crumpling pick-place."""


def random_perturbation(rng: np.random.Generator, xy: np.ndarray) -> tuple[int, np.ndarray]:
    """One random crumpling move: a bead index and a target xy, a random distance away in a
    random direction, kept inside the workspace with ``PERTURB_MARGIN``."""
    i = int(rng.integers(xy.shape[0]))
    dist = rng.uniform(*PERTURB_DISTANCE_RANGE)
    ang = rng.uniform(0.0, 2.0 * np.pi)
    target = xy[i] + dist * np.array([np.cos(ang), np.sin(ang)])
    lo = WORKSPACE_BOUNDS[:, 0] + PERTURB_MARGIN
    hi = WORKSPACE_BOUNDS[:, 1] - PERTURB_MARGIN
    return i, np.clip(target, lo, hi)
