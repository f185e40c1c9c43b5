"""Bead chains: the rope (24 beads) and the closed rope ring (32 beads).

As in (Deformable) Ravens, a deformable 1-D object is a chain of small rigid boxes joined by
point-to-point constraints. Each constraint pins the next bead's centre to a point one rest
length ahead of the previous bead in that bead's own frame, so bead ``i`` behaves like a short
rod from its centre to bead ``i + 1`` and the chain bends freely at every bead. The ring is
closed by one more constraint from the last bead to the first.

Collision boxes are small (a 10 mm square footprint; 10 mm tall for the ring, 4 mm for the rope,
``ChainPhysics.bead_half_height``) for stable stacking; the visual spheres are larger (7.5 mm
radius, 4 px across at 3.75 mm/px) and plainly coloured so the chain is clearly visible in the 128 px
image and rendering stays cheap and deterministic; ``bead_colors="hue"`` gives each bead its own.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np
import pybullet as p

from gym_deformable.tasks import BEAD_SPACING

BEAD_HALF_EXTENT: float = 0.005
BEAD_VISUAL_RADIUS: float = 0.0075
BEAD_MASS: float = 0.1
LINEAR_DAMPING: float = 0.5
ANGULAR_DAMPING: float = 0.5
"""Damping removes the ringing of the stiff constraint chain so it settles within a few dozen
240 Hz steps; it is far below what would make dragging look viscous."""
CONSTRAINT_MAX_FORCE: float = 100.0
SOLVER_ITERATIONS: int = 30
"""The world's constraint-solver iterations for both shipped objects (``ChainPhysics``)."""
ROPE_COLOR: tuple[float, float, float, float] = (0.85, 0.25, 0.10, 1.0)
RING_COLOR: tuple[float, float, float, float] = (0.10, 0.35, 0.85, 1.0)
BEAD_COLORS: tuple[str, ...] = ("uniform", "hue")
"""How the beads look: ``"uniform"`` (the paper's object, one colour along its whole length), or
``"hue"`` (bead i has its own hue, ``bead_hue``), a marked object whose beads an image tells
apart (docs/benchmarks.md section 3, "Beads an image can tell apart")."""
ROPE_HUE_SPAN: float = 0.8
"""A rope's hues run from 0 (red) to this at its far end, short of the full circle so that its two
ends differ; a ring's go once round."""


def bead_hue(index: int | np.ndarray, n: int, is_ring: bool) -> float | np.ndarray:
    """Hue in [0, 1) of bead ``index`` of ``n`` under ``bead_colors="hue"``."""
    return index / n if is_ring else ROPE_HUE_SPAN * index / (n - 1)


def hue_fraction(hue: np.ndarray, is_ring: bool) -> np.ndarray:
    """``bead_hue`` inverted: where along the object (0 to 1; a ring's 1 is its 0) a hue in [0, 1)
    lies. A rope's reds just below hue 1 are its first bead's, wrapped round."""
    hue = np.asarray(hue, dtype=np.float64)
    if is_ring:
        return hue % 1.0
    hue = np.where(hue > (1 + ROPE_HUE_SPAN) / 2, hue - 1.0, hue)
    return np.clip(hue / ROPE_HUE_SPAN, 0.0, 1.0)


def check_bead_colors(value: str, name: str = "bead_colors") -> None:
    """One check for every place that takes the setting (``name``: the flag the user typed)."""
    if value not in BEAD_COLORS:
        raise ValueError(f"{name} must be one of {BEAD_COLORS}, got {value!r}")


def bead_rgba(index: int, n: int, is_ring: bool, colors: str) -> tuple[float, float, float, float]:
    check_bead_colors(colors)
    if colors == "uniform":
        return RING_COLOR if is_ring else ROPE_COLOR
    return (*colorsys.hsv_to_rgb(float(bead_hue(index, n, is_ring)), 0.9, 0.9), 1.0)


@dataclass(frozen=True)
class ChainPhysics:
    """What makes one object handle the way it does under the suction cup.

    Bullet multiplies the lateral frictions of two touching bodies, so bead-on-table friction is
    ``bead_friction * table_friction`` and bead-on-bead friction ``bead_friction ** 2``.
    ``lift_height`` is how far a picked bead is raised before it is carried (the arm and the
    crumpling use the same motion). A low lift and a high table friction keep more of the chain on
    the table while a bead is dragged, so one move undoes less of a deformation and the oracle
    needs more actions (docs/benchmarks.md section 1). ``settle_max_steps`` caps the 240 Hz steps
    spent waiting for the chain to come to rest after a move (settling stops earlier once every
    bead is still): a rough table makes the chain stick and slip for longer.
    """

    bead_friction: float
    table_friction: float
    lift_height: float
    settle_max_steps: int = 120
    bead_half_height: float = BEAD_HALF_EXTENT
    """Half-height of a bead's collision box (its footprint stays 2 x ``BEAD_HALF_EXTENT``
    square): a flat bead tips onto an edge only under a larger pull than a cube."""
    solver_iterations: int = SOLVER_ITERATIONS
    """The world's constraint-solver iterations (carrying a ring bead uses at least
    ``robot.CARRY_SOLVER_ITERATIONS``): on a rough table more are needed to keep the chain
    from being left stretched, at a cost in speed."""
    constraint_max_force: float = CONSTRAINT_MAX_FORCE
    """Newtons a bead-to-bead constraint may apply. Each constraint pins the next bead to a point
    in the previous bead's frame, so a tilted bead pulls its neighbour down; with flat beads the
    full 100 N pressed one through the table."""
    relax_friction: float | None = None
    """Bead-on-table friction while the chain relaxes after it settles, or None for no relaxation.
    On a rough table friction can hold a chain that the constraints have not yet pulled together;
    when settling leaves a constraint stretched past ``relax_tolerance``, every bead's friction
    drops (to ``relax_friction / table_friction``, so bead on bead becomes slippery too) until the
    stretch is half the tolerance or ``relax_max_steps`` have passed, and is then restored."""
    relax_tolerance: float = 0.002
    """Constraint stretch (metres) that starts a relaxation."""
    relax_max_steps: int = 1000
    """Cap on the 240 Hz steps of one relaxation: most take 10 to 30, but a fold whose own bead lay
    where the next had to go took 900 to come free (docs/benchmarks.md section 1)."""

    def __post_init__(self) -> None:
        for name in ("bead_friction", "table_friction", "constraint_max_force", "relax_tolerance"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.lift_height <= 0.1:
            raise ValueError(f"lift_height must be in (0, 0.1] metres, got {self.lift_height}")
        if not 0.0 < self.bead_half_height <= BEAD_HALF_EXTENT:
            raise ValueError(
                f"bead_half_height must be in (0, {BEAD_HALF_EXTENT}] metres, got {self.bead_half_height}"
            )
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {self.solver_iterations}")
        if self.relax_friction is not None and not self.relax_friction > 0.0:
            raise ValueError(f"relax_friction must be > 0 or None, got {self.relax_friction}")
        for name in ("settle_max_steps", "relax_max_steps"):
            if getattr(self, name) < 10:
                raise ValueError(f"{name} must be >= 10, got {getattr(self, name)}")


PHYSICS: dict[str, ChainPhysics] = {
    "rope": ChainPhysics(
        bead_friction=1.0,
        table_friction=4.0,
        lift_height=0.03,
        bead_half_height=0.002,
        constraint_max_force=30.0,
        relax_friction=0.3,
    ),
    "ring": ChainPhysics(bead_friction=1.0, table_friction=1.0, lift_height=0.02),
}
"""Per object, so one object can be tuned without touching the other (the generated data and
every result depend on these). The rope lies on a rough table (bead on table 4.0) and has flat
beads (4 mm thick, so a pulled bead tips onto an edge less often): more of it stays where it lies
while one bead is carried (3 cm up, within Deformable Ravens' 2-4 cm), so one move undoes less of
a deformation (the oracle's sequences: 55 % in 4..19 on 100 tasks, 46 % on 1,200, where the goal
shape, not the physics, sets the length; docs/benchmarks.md section 1). Friction that
rough leaves the chain held stretched after settling, so it relaxes (``relax_friction``), and its
constraints are capped at 30 N (100 N pulled a bead through the table). The ring keeps the
earlier physics, friction 1.0 and a 2 cm lift (with 0.5 the dragged chain slid and the oracle
stalled, shared/reference/anchors.md), whose lengths already follow the paper's.
docs/benchmarks.md section 1 has every setting tried."""


class BeadChain:
    """A chain of ``n`` beads in one pybullet client (open rope or closed ring)."""

    def __init__(
        self,
        client: int,
        n: int,
        is_ring: bool,
        physics: ChainPhysics,
        spacing: float = BEAD_SPACING,
        colors: str = "uniform",
    ) -> None:
        self.client = client
        self.physics = physics
        self.n = n
        self.is_ring = is_ring
        self.spacing = spacing
        col = p.createCollisionShape(
            p.GEOM_BOX,
            halfExtents=[BEAD_HALF_EXTENT, BEAD_HALF_EXTENT, physics.bead_half_height],
            physicsClientId=client,
        )
        vis = p.createVisualShape(
            p.GEOM_SPHERE,
            radius=BEAD_VISUAL_RADIUS,
            rgbaColor=bead_rgba(0, n, is_ring, colors),
            physicsClientId=client,
        )
        self.ids: list[int] = []
        for i in range(n):
            bid = p.createMultiBody(
                baseMass=BEAD_MASS,
                baseCollisionShapeIndex=col,
                baseVisualShapeIndex=vis,
                basePosition=[0.4 + i * spacing, 0.0, physics.bead_half_height],
                physicsClientId=client,
            )
            p.changeDynamics(
                bid,
                -1,
                lateralFriction=physics.bead_friction,
                linearDamping=LINEAR_DAMPING,
                angularDamping=ANGULAR_DAMPING,
                physicsClientId=client,
            )
            if colors != "uniform":  # one visual shape, recoloured per body: physics untouched
                rgba = bead_rgba(i, n, is_ring, colors)
                p.changeVisualShape(bid, -1, rgbaColor=rgba, physicsClientId=client)
            self.ids.append(bid)
        self.edges: list[tuple[int, int]] = [(i, i + 1) for i in range(n - 1)]
        if is_ring:
            self.edges.append((n - 1, 0))
        self.constraints: list[int] = []
        for a, b in self.edges:
            cid = p.createConstraint(
                self.ids[a],
                -1,
                self.ids[b],
                -1,
                p.JOINT_POINT2POINT,
                [0, 0, 0],
                parentFramePosition=[spacing, 0, 0],
                childFramePosition=[0, 0, 0],
                physicsClientId=client,
            )
            p.changeConstraint(cid, maxForce=physics.constraint_max_force, physicsClientId=client)
            self.constraints.append(cid)

    def set_xy(self, xy: np.ndarray) -> None:
        """Teleport the beads onto the table at ``(n, 2)`` xy, at rest, each turned towards its
        successor so the constraints hold (exactly when consecutive beads are one rest length
        apart)."""
        xy = np.asarray(xy, dtype=np.float64)
        nxt = np.roll(xy, -1, axis=0)
        d = nxt - xy
        if not self.is_ring:
            d[-1] = xy[-1] - xy[-2]
        yaw = np.arctan2(d[:, 1], d[:, 0])
        for i, bid in enumerate(self.ids):
            orn = p.getQuaternionFromEuler([0.0, 0.0, float(yaw[i])])
            p.resetBasePositionAndOrientation(
                bid,
                [float(xy[i, 0]), float(xy[i, 1]), self.physics.bead_half_height],
                orn,
                physicsClientId=self.client,
            )
            p.resetBaseVelocity(bid, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def positions(self) -> np.ndarray:
        """Bead centres ``(n, 3)`` in metres."""
        return np.array(
            [p.getBasePositionAndOrientation(b, physicsClientId=self.client)[0] for b in self.ids]
        )

    def xy(self) -> np.ndarray:
        """Bead centres projected on the table, ``(n, 2)`` metres."""
        return self.positions()[:, :2]

    def max_speed(self) -> float:
        """Largest bead linear speed (m/s), used to stop settling early."""
        return max(
            float(np.linalg.norm(p.getBaseVelocity(b, physicsClientId=self.client)[0])) for b in self.ids
        )

    def set_bead_friction(self, friction: float) -> None:
        """Every bead's lateral friction (Bullet multiplies it with the table's and the other bead's)."""
        for b in self.ids:
            p.changeDynamics(b, -1, lateralFriction=friction, physicsClientId=self.client)

    def constraint_errors(self) -> np.ndarray:
        """Distance (metres) between the two ends of every constraint: how far the chain is
        stretched beyond its rest shape."""
        errs = []
        for a, b in self.edges:
            pa, oa = p.getBasePositionAndOrientation(self.ids[a], physicsClientId=self.client)
            pb, _ = p.getBasePositionAndOrientation(self.ids[b], physicsClientId=self.client)
            rot = np.array(p.getMatrixFromQuaternion(oa)).reshape(3, 3)
            pivot = np.array(pa) + rot @ np.array([self.spacing, 0.0, 0.0])
            errs.append(float(np.linalg.norm(pivot - np.array(pb))))
        return np.array(errs)
