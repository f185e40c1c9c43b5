"""A 6-DoF arm with a suction cup that executes every pick-and-place.

The paper used a UR5; pybullet_data ships no UR5, so we use its ``xarm/xarm6_robot.urdf``
(UFactory xArm6, ~0.7 m reach) with a small suction-cup body rigidly following the flange.
The arm is driven kinematically (IK + ``resetJointState``, ~0.15 ms per solve) and never
collides with anything, which keeps it cheap and unable to disturb the chain by accident; the
cup touches beads only through suction. Suction works as in Ravens: on contact (a closest-points
query between the cup and the beads) a point-to-point constraint ties the touched bead to the
cup; releasing removes it.

The motion is what makes the greedy oracle work (shared/reference/anchors.md): lift only a
little (the object's ``ChainPhysics.lift_height``, 3 cm for the rope, 2 cm for the ring) at 1 mm
per 240 Hz step, move at 2 mm per step, lower at 1 mm per step, then let the chain settle, stop
as soon as it is still, and relax it if friction holds it stretched (``relax``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from gym_deformable.objects import BeadChain

ARM_URDF: str = "xarm/xarm6_robot.urdf"
ARM_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
EE_LINK: int = 6
TOOL_LENGTH: float = 0.05
"""Flange to suction-cup tip (metres)."""
CUP_RADIUS: float = 0.006
HOME_TIP: tuple[float, float, float] = (0.02, 0.0, 0.42)
"""Tip position of the home pose: above and behind the base, outside the camera's view."""
APPROACH_HEIGHT: float = 0.03
DESCENT_STEP: float = 0.001
CONTACT_DISTANCE: float = 0.0005
LIFT_STEP: float = 0.001
MOVE_STEP: float = 0.002
SETTLE_MIN_STEPS: int = 10
SETTLE_SPEED: float = 0.004
"""Settling stops once every bead is slower than this (m/s)."""
REACH_TOLERANCE: float = 0.004
"""A tip target the IK misses by more than this (metres) counts as unreachable."""
SUCTION_MAX_FORCE: float = 100.0
CARRY_SOLVER_ITERATIONS: int = 60
"""Solver iterations while a ring bead is held (lift, carry, lower): a dragged ring (a closed
loop of constraints) stretched them up to 3.2 mm with the world's 30. The open rope stays at
1.3 mm with 30 and keeps them (its oracle episodes are unchanged); settling always uses the
world's setting."""
CRUMPLE_LIFT_STEP: float = 0.004
"""Lift / lower speed (metres per 240 Hz step) of the arm-less crumpling suction."""
CRUMPLE_SETTLE_STEPS: int = 20
"""Settling cap between two crumpling moves (the last move of a crumple settles fully)."""
_DOWN = p.getQuaternionFromEuler([np.pi, 0.0, 0.0])


@dataclass
class PickPlaceResult:
    """Outcome of one primitive: whether a bead was held and whether every target was
    reachable (an unreachable pick is reported, never raised)."""

    pick_succeeded: bool
    reachable: bool
    picked_bead: int | None


def settle(client: int, chain: BeadChain, max_steps: int | None = None) -> int:
    """Step until the chain is still (checked every 5 steps) or ``max_steps`` (default: the
    chain's ``settle_max_steps``), then relax it if it was left stretched; returns steps."""
    if max_steps is None:
        max_steps = chain.physics.settle_max_steps
    steps = 0
    while steps < max_steps:
        for _ in range(5):
            p.stepSimulation(physicsClientId=client)
        steps += 5
        if steps >= SETTLE_MIN_STEPS and chain.max_speed() < SETTLE_SPEED:
            break
    return steps + relax(client, chain)


def relax(client: int, chain: BeadChain) -> int:
    """Let the constraints pull a chain that friction holds stretched back together on slippery
    beads (``ChainPhysics.relax_friction``), checked every 10 steps; returns steps (0 when the
    object does not relax or nothing is stretched past its ``relax_tolerance``)."""
    physics = chain.physics
    if physics.relax_friction is None or chain.constraint_errors().max() <= physics.relax_tolerance:
        return 0
    chain.set_bead_friction(physics.relax_friction / physics.table_friction)
    steps = 0
    while steps < physics.relax_max_steps:
        for _ in range(10):
            p.stepSimulation(physicsClientId=client)
        steps += 10
        if chain.constraint_errors().max() <= physics.relax_tolerance / 2:
            break
    chain.set_bead_friction(physics.bead_friction)
    return steps


def _segment(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """Waypoints from ``a`` (excluded) to ``b`` (included) at most ``step`` apart."""
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
    t = np.arange(1, n + 1) / n
    return a[None] + (b - a)[None] * t[:, None]


class SuctionArm:
    """xArm6 + suction cup in one pybullet client."""

    def __init__(self, client: int) -> None:
        self.client = client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        self.arm = p.loadURDF(ARM_URDF, [0, 0, 0], useFixedBase=True, physicsClientId=client)
        for link in range(-1, p.getNumJoints(self.arm, physicsClientId=client)):
            p.setCollisionFilterGroupMask(self.arm, link, 0, 0, physicsClientId=client)
        cup_col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=CUP_RADIUS, height=TOOL_LENGTH, physicsClientId=client
        )
        cup_vis = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=CUP_RADIUS,
            length=TOOL_LENGTH,
            rgbaColor=(0.2, 0.2, 0.2, 1.0),
            physicsClientId=client,
        )
        # Mass 0: a kinematic body that we place at the flange every step.
        self.cup = p.createMultiBody(0, cup_col, cup_vis, [0, 0, 1], physicsClientId=client)
        p.setCollisionFilterGroupMask(self.cup, -1, 0, 0, physicsClientId=client)
        self.suction: int | None = None
        self.held: int | None = None
        self.home_q = self._solve_ik(np.array(HOME_TIP), iterations=20)
        self.go_home()

    # --- kinematics -----------------------------------------------------------------------
    def _set_q(self, q: np.ndarray) -> None:
        for k, j in enumerate(ARM_JOINTS):
            p.resetJointState(self.arm, j, float(q[k]), physicsClientId=self.client)

    def _solve_ik(self, tip: np.ndarray, iterations: int = 1) -> np.ndarray:
        flange = np.asarray(tip, dtype=np.float64) + np.array([0.0, 0.0, TOOL_LENGTH])
        q = np.zeros(len(ARM_JOINTS))
        for _ in range(iterations):
            q = np.array(
                p.calculateInverseKinematics(
                    self.arm,
                    EE_LINK,
                    flange.tolist(),
                    _DOWN,
                    maxNumIterations=50,
                    residualThreshold=1e-5,
                    physicsClientId=self.client,
                )
            )
            self._set_q(q)
        return q

    def tip_position(self) -> np.ndarray:
        """Actual suction-cup tip (metres), from forward kinematics of the current joints."""
        pos, _ = p.getBasePositionAndOrientation(self.cup, physicsClientId=self.client)
        rot = p.getMatrixFromQuaternion(
            p.getBasePositionAndOrientation(self.cup, physicsClientId=self.client)[1]
        )
        axis = np.array(rot).reshape(3, 3)[:, 2]
        return np.array(pos) + axis * (0.5 * TOOL_LENGTH)

    def move_tip(self, tip: np.ndarray, iterations: int = 3) -> float:
        """Put the arm (and cup) so the tip is at ``tip``; returns the remaining tip error.

        IK is re-solved from the new joints up to ``iterations`` times until the tip is within
        0.5 mm (one solve suffices along a smooth path; folding near the base needs more)."""
        tip = np.asarray(tip, dtype=np.float64)
        err = np.inf
        for _ in range(max(1, iterations)):
            self._solve_ik(tip, 1)
            state = p.getLinkState(
                self.arm, EE_LINK, computeForwardKinematics=True, physicsClientId=self.client
            )
            flange, orn = np.array(state[4]), state[5]
            axis = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
            centre = flange + axis * (0.5 * TOOL_LENGTH)
            err = float(np.linalg.norm(centre + axis * (0.5 * TOOL_LENGTH) - tip))
            if err < 5e-4:
                break
        p.resetBasePositionAndOrientation(self.cup, centre.tolist(), orn, physicsClientId=self.client)
        return err

    def go_home(self) -> None:
        """Fold the arm above and behind its base, out of the camera's view."""
        self._set_q(self.home_q)
        self.move_tip(np.array(HOME_TIP), iterations=1)

    # --- suction --------------------------------------------------------------------------
    def touching(self, chain: BeadChain, near_xy: np.ndarray) -> int | None:
        """Index of a bead in contact with the cup (closest-points query), nearest first."""
        xy = chain.xy()
        order = np.argsort(np.linalg.norm(xy - near_xy, axis=1))
        for i in order[:6]:
            pts = p.getClosestPoints(
                self.cup, chain.ids[int(i)], CONTACT_DISTANCE, physicsClientId=self.client
            )
            if pts:
                return int(i)
        return None

    def attach(self, chain: BeadChain, index: int) -> None:
        """Tie bead ``index`` to the cup where it currently is (no jump)."""
        cup_pos, cup_orn = p.getBasePositionAndOrientation(self.cup, physicsClientId=self.client)
        bead_pos, _ = p.getBasePositionAndOrientation(chain.ids[index], physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(cup_pos, cup_orn)
        local, _ = p.multiplyTransforms(inv_pos, inv_orn, bead_pos, [0, 0, 0, 1])
        self.suction = p.createConstraint(
            self.cup,
            -1,
            chain.ids[index],
            -1,
            p.JOINT_POINT2POINT,
            [0, 0, 0],
            parentFramePosition=local,
            childFramePosition=[0, 0, 0],
            physicsClientId=self.client,
        )
        p.changeConstraint(self.suction, maxForce=SUCTION_MAX_FORCE, physicsClientId=self.client)
        self.held = index

    def release(self) -> None:
        """Switch suction off."""
        if self.suction is not None:
            p.removeConstraint(self.suction, physicsClientId=self.client)
        self.suction = None
        self.held = None

    # --- primitive ------------------------------------------------------------------------
    def pick_place(self, chain: BeadChain, pick_xy: np.ndarray, place_xy: np.ndarray) -> PickPlaceResult:
        """Approach above ``pick_xy``, descend until the cup touches a bead, attach, lift it by
        the chain's ``lift_height``, carry the tip to ``place_xy``, lower, release, go home and
        let the chain settle.

        The approach and descent move only the (non-colliding) arm, so they need no physics
        steps; lifting, carrying, lowering and settling are simulated at 240 Hz.
        """
        pick_xy = np.asarray(pick_xy, dtype=np.float64)
        place_xy = np.asarray(place_xy, dtype=np.float64)
        top = float(chain.positions()[:, 2].max()) + chain.physics.bead_half_height
        above = np.array([pick_xy[0], pick_xy[1], top + APPROACH_HEIGHT])
        if self.move_tip(above, iterations=30) > REACH_TOLERANCE:
            self.go_home()
            return PickPlaceResult(False, False, None)
        z = above[2]
        bead = None
        while z > 0.0:
            z -= DESCENT_STEP
            self.move_tip(np.array([pick_xy[0], pick_xy[1], z]))
            bead = self.touching(chain, pick_xy)
            if bead is not None:
                break
        if bead is None:
            self.go_home()
            return PickPlaceResult(False, True, None)
        self.attach(chain, bead)
        contact = np.array([pick_xy[0], pick_xy[1], z])
        lifted = contact + np.array([0.0, 0.0, chain.physics.lift_height])
        carried = np.array([place_xy[0], place_xy[1], lifted[2]])
        lowered = np.array([place_xy[0], place_xy[1], contact[2]])
        reachable = True
        base_iterations = p.getPhysicsEngineParameters(physicsClientId=self.client)["numSolverIterations"]
        if chain.is_ring:
            p.setPhysicsEngineParameter(
                numSolverIterations=max(CARRY_SOLVER_ITERATIONS, base_iterations), physicsClientId=self.client
            )
        for target, step in ((lifted, LIFT_STEP), (carried, MOVE_STEP), (lowered, LIFT_STEP)):
            start = self.tip_position()
            for wp in _segment(start, target, step):
                if self.move_tip(wp) > REACH_TOLERANCE:
                    reachable = False
                p.stepSimulation(physicsClientId=self.client)
        if chain.is_ring:
            p.setPhysicsEngineParameter(numSolverIterations=base_iterations, physicsClientId=self.client)
        self.release()
        self.go_home()
        settle(self.client, chain)
        return PickPlaceResult(True, reachable, bead)


class FreeSuction:
    """A bare suction point without an arm, used only to crumple initial configurations
    quickly with the same lift / carry / lower motion (physically valid, never rendered)."""

    def __init__(self, client: int) -> None:
        self.client = client
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, physicsClientId=client)
        self.body = p.createMultiBody(0, col, -1, [0, 0, -1], physicsClientId=client)
        p.setCollisionFilterGroupMask(self.body, -1, 0, 0, physicsClientId=client)

    def move_bead(
        self,
        chain: BeadChain,
        index: int,
        target_xy: np.ndarray,
        move_step: float = 3 * MOVE_STEP,
        settle_steps: int = 40,
    ) -> None:
        """Lift bead ``index`` by the chain's ``lift_height``, carry it to ``target_xy``, lower,
        release and settle for at most ``settle_steps`` (a crumpling move followed by another
        may settle less)."""
        start = chain.positions()[index]
        p.resetBasePositionAndOrientation(
            self.body, start.tolist(), [0, 0, 0, 1], physicsClientId=self.client
        )
        cid = p.createConstraint(
            self.body,
            -1,
            chain.ids[index],
            -1,
            p.JOINT_POINT2POINT,
            [0, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            physicsClientId=self.client,
        )
        p.changeConstraint(cid, maxForce=SUCTION_MAX_FORCE, physicsClientId=self.client)
        lifted = start + np.array([0.0, 0.0, chain.physics.lift_height])
        carried = np.array([target_xy[0], target_xy[1], lifted[2]])
        lowered = np.array([target_xy[0], target_xy[1], start[2]])
        pos = start
        fast = CRUMPLE_LIFT_STEP
        for target, step in ((lifted, fast), (carried, move_step), (lowered, fast)):
            for wp in _segment(pos, target, step):
                p.resetBasePositionAndOrientation(
                    self.body, wp.tolist(), [0, 0, 0, 1], physicsClientId=self.client
                )
                p.stepSimulation(physicsClientId=self.client)
            pos = target
        p.removeConstraint(cid, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(self.body, [0, 0, -1], [0, 0, 0, 1], physicsClientId=self.client)
        settle(self.client, chain, max_steps=settle_steps)
