"""DeformableEnv behaviour: API contract, physics sanity, determinism, oracle progress."""

from __future__ import annotations

from collections.abc import Iterator

import gym_deformable  # noqa: F401  (registers the ids)
import gymnasium as gym
import numpy as np
import pytest
from gym_deformable.camera import SUCCESS_THRESHOLD_M, WORKSPACE_BOUNDS
from gym_deformable.env import DeformableEnv
from gym_deformable.state import unpack_environment_state
from gym_deformable.tasks import ROPE_SHAPES, ring_template, rope_template
from gymnasium.utils.env_checker import check_env

INFO_KEYS = {"is_success", "distance", "distance_px", "pick_succeeded", "action_clipped", "n_actions"}


@pytest.fixture(scope="module")
def rope_env() -> Iterator[DeformableEnv]:
    env = DeformableEnv("rope")
    yield env
    env.close()


@pytest.fixture(scope="module")
def ring_env() -> Iterator[DeformableEnv]:
    env = DeformableEnv("ring")
    yield env
    env.close()


def test_constructor_validates_arguments() -> None:
    for kwargs in ({"object": "cloth"}, {"obs_type": "rgb"}, {"render_mode": "human"}, {"image_size": 3}):
        with pytest.raises(ValueError):
            DeformableEnv(**kwargs)


def test_gym_make_registration() -> None:
    for env_id, n in (("gym_deformable/Rope-v0", 24), ("gym_deformable/RopeRing-v0", 32)):
        env = gym.make(env_id)
        assert env.spec is not None and env.spec.max_episode_steps == 20
        obs, info = env.reset(seed=0)
        assert INFO_KEYS <= set(info)
        assert obs["pixels"]["top"].shape == (128, 128, 3)
        assert obs["pixels"]["goal"].dtype == np.uint8
        assert unpack_environment_state(obs["environment_state"])[0].shape == (n, 2)
        assert env.observation_space.contains(obs)
        env.close()


def test_goal_shapes_draw_only_those_goals_and_all_of_them_are_the_default() -> None:
    """A subset draws its goals from those shapes alone; all shapes, in any order, give the same
    tasks per seed as no subset (so the usual held-out tasks stay what they were)."""
    plain = DeformableEnv("rope", obs_type="state")
    every = DeformableEnv("rope", obs_type="state", goal_shapes=tuple(reversed(ROPE_SHAPES)))
    only = DeformableEnv("rope", obs_type="state", goal_shapes=["N"])
    seen = set()
    for seed in range(8):
        plain.reset(seed=seed)
        every.reset(seed=seed)
        only.reset(seed=seed)
        seen.add(plain.task_plan.shape)
        assert every.task_plan.shape == plain.task_plan.shape
        np.testing.assert_array_equal(every.goal_xy, plain.goal_xy)
        assert only.task_plan.shape == "N"
    assert len(seen) > 1  # the plain env did draw other shapes on these seeds
    env = gym.make("gym_deformable/RopeRing-v0", goal_shapes=["square"])
    env.reset(seed=0)
    assert env.unwrapped.task_plan.shape == "square"
    for env_ in (plain, every, only, env):
        env_.close()
    for obj, bad in (("ring", ["N"]), ("rope", []), ("rope", ["n"])):
        with pytest.raises(ValueError, match="goal shapes must be a non-empty subset"):
            DeformableEnv(obj, obs_type="state", goal_shapes=bad)


def test_hue_beads_look_apart_and_move_as_the_papers_do() -> None:
    """``bead_colors="hue"``: each bead's pixel shows its own hue (``objects.bead_hue``), while the
    tasks and the physics are the plain env's to the last bit: same goal, same beads after a step."""
    from gym_deformable.camera import table_to_pixel
    from gym_deformable.objects import bead_hue
    from matplotlib.colors import rgb_to_hsv

    plain, marked = DeformableEnv("rope"), DeformableEnv("rope", bead_colors="hue")
    obs_plain, _ = plain.reset(seed=4)
    obs, _ = marked.reset(seed=4)
    np.testing.assert_array_equal(marked.goal_xy, plain.goal_xy)
    np.testing.assert_array_equal(marked.chain.xy(), plain.chain.xy())
    assert not np.array_equal(obs["pixels"]["top"], obs_plain["pixels"]["top"])
    bead = marked.chain.xy()[3]
    action = np.concatenate([bead, bead + [0.05, 0.02]]).astype(np.float32)
    plain.step(action)
    marked.step(action)
    np.testing.assert_array_equal(marked.chain.xy(), plain.chain.xy())
    # laid out straight, every bead's centre pixel is its own
    line = {"initial_xy": rope_template("line") + WORKSPACE_BOUNDS.mean(axis=1)}
    (obs, _), (obs_plain, _) = marked.reset(seed=0, options=line), plain.reset(seed=0, options=line)
    rc = np.floor([table_to_pixel(b) for b in marked.chain.xy()]).astype(int)
    hsv = rgb_to_hsv(obs["pixels"]["top"][rc[:, 0], rc[:, 1]] / 255.0)
    assert np.all(hsv[:, 1] > 0.5) and np.abs(hsv[:, 0] - bead_hue(np.arange(24), 24, False)).max() < 0.05
    assert np.ptp(rgb_to_hsv(obs_plain["pixels"]["top"][rc[:, 0], rc[:, 1]] / 255.0)[:, 0]) < 0.05
    plain.close()
    marked.close()
    with pytest.raises(ValueError, match="bead_colors must be one of"):
        DeformableEnv("rope", bead_colors="striped")


def test_check_env(rope_env: DeformableEnv) -> None:
    check_env(rope_env)


def test_bad_actions(rope_env: DeformableEnv) -> None:
    rope_env.reset(seed=3)
    with pytest.raises(ValueError, match="finite"):
        rope_env.step(np.array([np.nan, 0.0, 0.4, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        rope_env.step(np.array([0.4, 0.0, np.inf, 0.0]))
    with pytest.raises(ValueError):
        rope_env.step(np.zeros(3))
    pick = rope_env.bead_positions()[5, :2]
    _, _, _, _, info = rope_env.step(np.array([pick[0], pick[1], 2.0, -3.0]))
    assert info["action_clipped"] and info["pick_succeeded"]
    assert np.all(rope_env.bead_positions()[:, :2] < WORKSPACE_BOUNDS[:, 1] + 0.3)
    ok = rope_env.oracle_action()
    _, _, _, _, info = rope_env.step(ok)
    assert not info["action_clipped"] and info["n_actions"] == 2


def test_missed_pick_is_reported(rope_env: DeformableEnv) -> None:
    line = rope_template("line") + np.array([0.40, -0.10])
    rope_env.reset(seed=0, options={"initial_xy": line, "goal_xy": line + [0.0, 0.15]})
    assert rope_env.task_plan.shape == "given"  # not a shape sampled beside the given goal
    before = rope_env.bead_positions()
    _, _, _, _, info = rope_env.step(np.array([0.6, 0.2, 0.3, 0.2], np.float32))
    assert not info["pick_succeeded"]
    np.testing.assert_allclose(rope_env.bead_positions(), before, atol=1e-6)


def test_reset_with_options(ring_env: DeformableEnv) -> None:
    goal = ring_template("square") + np.array([0.40, 0.05])
    initial = ring_template("circle") + np.array([0.45, -0.08])
    obs, info = ring_env.reset(seed=0, options={"initial_xy": initial, "goal_xy": goal})
    cur, g, is_ring = unpack_environment_state(obs["environment_state"])
    assert is_ring
    np.testing.assert_allclose(g, goal, atol=3e-3)
    np.testing.assert_allclose(cur, initial, atol=3e-3)
    assert not info["is_success"] and info["distance"] > 0.05
    assert info["distance_px"] == pytest.approx(info["distance"] / 0.001644)
    # Goal only: initial is sampled (crumpled) around it.
    obs, info = ring_env.reset(seed=1, options={"goal_xy": goal})
    np.testing.assert_allclose(unpack_environment_state(obs["environment_state"])[1], goal, atol=3e-3)
    assert info["distance"] > 0.02
    # Solved from the start when initial == goal (reversed order counts too).
    _, info = ring_env.reset(seed=2, options={"initial_xy": goal[::-1], "goal_xy": goal})
    assert info["is_success"]
    for bad in (
        {"goal_xy": goal[:5]},
        {"goal_xy": goal + 1.0},
        {"initial_xy": goal * 2.0},
        {"goal_xy": np.full((32, 2), np.nan)},
        {"typo": goal},
    ):
        with pytest.raises(ValueError):
            ring_env.reset(seed=0, options=bad)


def test_seeded_determinism(rope_env: DeformableEnv) -> None:
    other = DeformableEnv("rope")
    try:
        a, _ = rope_env.reset(seed=11)
        b, _ = other.reset(seed=11)
        for key in ("top", "goal"):
            assert a["pixels"][key].tobytes() == b["pixels"][key].tobytes()
        assert a["environment_state"].tobytes() == b["environment_state"].tobytes()
        act = rope_env.oracle_action()
        sa = rope_env.step(act)[0]
        sb = other.step(act)[0]
        assert sa["pixels"]["top"].tobytes() == sb["pixels"]["top"].tobytes()
        # Same env, same seed again (after steps): identical task.
        c, _ = rope_env.reset(seed=11)
        assert c["pixels"]["top"].tobytes() == a["pixels"]["top"].tobytes()
        d, _ = rope_env.reset(seed=12)
        assert d["pixels"]["goal"].tobytes() != a["pixels"]["goal"].tobytes()
    finally:
        other.close()


@pytest.mark.parametrize("object_name", ["rope", "ring"])
def test_random_actions_keep_physics_sane(
    object_name: str, rope_env: DeformableEnv, ring_env: DeformableEnv
) -> None:
    env = rope_env if object_name == "rope" else ring_env
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    lo, hi = env.action_space.low, env.action_space.high
    picks = 0
    for i in range(15):
        if i % 2:
            a = rng.uniform(lo, hi)
        else:  # half the actions grab a bead so the chain really gets dragged around
            pos = env.bead_positions()
            a = np.concatenate([pos[rng.integers(len(pos)), :2], rng.uniform(lo[:2], hi[:2])])
        _, _, _, _, info = env.step(a.astype(np.float32))
        picks += int(info["pick_succeeded"])
        pos = env.bead_positions()
        assert np.all(np.isfinite(pos))
        # resting on the table (a bead centre sits its collision box's half-height above it)
        assert pos[:, 2].min() > 0.5 * env.chain.physics.bead_half_height and pos[:, 2].max() < 0.03
        assert np.all(np.abs(pos[:, 0] - 0.4) < 0.5) and np.all(np.abs(pos[:, 1]) < 0.5)
        assert env.constraint_errors().max() < 0.003  # metres of stretch, rest length 14.7 mm
    assert picks >= 7


def test_oracle_reduces_distance(rope_env: DeformableEnv, ring_env: DeformableEnv) -> None:
    for env in (rope_env, ring_env):
        _, info = env.reset(seed=21)
        dists = [info["distance"]]
        for _ in range(4):
            _, reward, terminated, truncated, info = env.step(env.oracle_action())
            dists.append(info["distance"])
            assert not truncated
            assert reward == -1.0  # one action's cost
            if terminated:
                assert info["is_success"]
                break
        assert dists[-1] < 0.7 * dists[0]
        assert info["pick_succeeded"]


@pytest.mark.parametrize("offset_cm", [1.3, 2.0])
def test_success_is_the_papers_threshold_and_ends_the_episode(rope_env: DeformableEnv, offset_cm) -> None:
    """A rope laid beside its straight goal, 1.3 or 2.0 cm off (the threshold: 1.644 cm), then
    an action that picks the empty table: success, and termination, exactly on the near side."""
    from gym_deformable import oracle

    goal = rope_template("line") + np.array([0.40, 0.0])  # along y, through the table's centre
    initial = goal + np.array([offset_cm / 100, 0.0])
    _, info = rope_env.reset(seed=0, options={"initial_xy": initial, "goal_xy": goal})
    assert info["distance"] == pytest.approx(offset_cm / 100, abs=2e-3)
    near = offset_cm / 100 < SUCCESS_THRESHOLD_M
    assert info["is_success"] is near
    corner = np.array([WORKSPACE_BOUNDS[0, 0] + 0.02, WORKSPACE_BOUNDS[1, 0] + 0.02])
    obs, _, terminated, truncated, info = rope_env.step(np.concatenate([corner, corner + 0.03]))
    assert not info["pick_succeeded"] and info["distance"] == pytest.approx(offset_cm / 100, abs=2e-3)
    assert info["is_success"] is near and terminated is near and not truncated
    current, goal_xy, _ = unpack_environment_state(obs["environment_state"])
    assert oracle.is_success(current, goal_xy, is_ring=False) is near  # the env's test is the oracle's


def test_render_matches_observation(rope_env: DeformableEnv) -> None:
    obs, _ = rope_env.reset(seed=4)
    frame = rope_env.render()
    assert frame is not None and frame.tobytes() == obs["pixels"]["top"].tobytes()
    # The goal image is not the current image (the task is not solved yet).
    assert frame.tobytes() != obs["pixels"]["goal"].tobytes()


def test_lerobot_rollout_marker_is_accepted_but_typos_are_not(rope_env: DeformableEnv) -> None:
    _, info = rope_env.reset(seed=3, options={"lerobot_new_rollout": True})
    assert "is_success" in info
    with pytest.raises(ValueError, match="unknown reset options"):
        rope_env.reset(seed=3, options={"goal_xyz": None})


def test_carry_solver_iterations_are_restored(ring_env: DeformableEnv) -> None:
    import pybullet as p
    from gym_deformable.objects import SOLVER_ITERATIONS

    ring_env.reset(seed=7)
    _, _, _, _, info = ring_env.step(ring_env.oracle_action())
    assert info["pick_succeeded"]
    params = p.getPhysicsEngineParameters(physicsClientId=ring_env.client)
    assert params["numSolverIterations"] == SOLVER_ITERATIONS  # raised only while carrying
    assert ring_env.constraint_errors().max() < 0.003


def test_chain_physics_is_per_object(rope_env: DeformableEnv, ring_env: DeformableEnv) -> None:
    import pybullet as p
    from gym_deformable.objects import PHYSICS, ChainPhysics

    for env, name in ((rope_env, "rope"), (ring_env, "ring")):
        physics = PHYSICS[name]
        assert env.chain.physics == physics
        table = p.getDynamicsInfo(env.table, -1, physicsClientId=env.client)
        bead = p.getDynamicsInfo(env.chain.ids[0], -1, physicsClientId=env.client)
        assert table[1] == pytest.approx(physics.table_friction)
        assert bead[1] == pytest.approx(physics.bead_friction)
        force = p.getConstraintInfo(env.chain.constraints[0], physicsClientId=env.client)[10]
        assert force == pytest.approx(physics.constraint_max_force)
    for bad in (
        {"bead_friction": 0.0},
        {"table_friction": -1.0},
        {"lift_height": 0.0},
        {"lift_height": 0.5},
        {"bead_half_height": 0.0},
        {"bead_half_height": 0.01},
        {"solver_iterations": 0},
        {"constraint_max_force": 0.0},
        {"relax_friction": 0.0},
        {"relax_tolerance": -0.001},
        {"relax_max_steps": 5},
    ):
        kwargs = {"bead_friction": 1.0, "table_friction": 1.0, "lift_height": 0.02} | bad
        with pytest.raises(ValueError):
            ChainPhysics(**kwargs)


def test_flat_beads_and_solver_iterations_come_from_the_objects_physics(monkeypatch) -> None:
    """The probe settings of docs/benchmarks.md section 1 reach the world: flat collision boxes
    resting at their half-height, the world's solver iterations, and the arm still picks."""
    import dataclasses

    import pybullet as p
    from gym_deformable.objects import PHYSICS

    flat = dataclasses.replace(PHYSICS["rope"], bead_half_height=0.003, solver_iterations=80)
    monkeypatch.setitem(PHYSICS, "rope", flat)
    env = DeformableEnv("rope", obs_type="state")
    try:
        env.reset(seed=3)
        assert p.getPhysicsEngineParameters(physicsClientId=env.client)["numSolverIterations"] == 80
        shape = p.getCollisionShapeData(env.chain.ids[0], -1, physicsClientId=env.client)[0]
        assert shape[3] == pytest.approx((0.01, 0.01, 0.006))  # full box dimensions
        env.chain.set_xy(env.chain.xy())  # laid flat: every centre its half-height above the table
        assert env.bead_positions()[:, 2] == pytest.approx(np.full(env.n_beads, 0.003))
        _, _, _, _, info = env.step(env.oracle_action())
        assert info["pick_succeeded"]
    finally:
        env.close()


def test_simulation_fingerprint_is_stable_and_changes_with_the_physics(monkeypatch) -> None:
    import dataclasses

    from gym_deformable import fingerprint
    from gym_deformable.objects import PHYSICS

    first = fingerprint._digest()
    assert len(first) == 16 and int(first, 16) >= 0
    assert fingerprint._digest() == first == fingerprint.simulation_fingerprint()
    # a last-digit change of the physics is another simulation
    monkeypatch.setitem(PHYSICS, "rope", dataclasses.replace(PHYSICS["rope"], lift_height=0.0201))
    assert fingerprint._digest() != first


def test_carry_lifts_the_cup_by_the_objects_lift_height(rope_env: DeformableEnv) -> None:
    import pybullet as p

    rope_env.reset(seed=2)
    action = rope_env.oracle_action()
    heights: list[float] = []
    step = p.stepSimulation

    def recording_step(*args: object, **kwargs: object) -> object:
        if rope_env.robot.held is not None:
            heights.append(float(rope_env.robot.tip_position()[2]))
        return step(*args, **kwargs)

    p.stepSimulation = recording_step
    try:
        _, _, _, _, info = rope_env.step(action)
    finally:
        p.stepSimulation = step
    assert info["pick_succeeded"] and heights
    rise = max(heights) - min(heights)  # the lowering ends at the height of the contact
    assert rise == pytest.approx(rope_env.chain.physics.lift_height, abs=0.0005)


def _stretched_rope(env: DeformableEnv) -> None:
    """The rope laid out straight with every constraint stretched 7 mm (half a rest length)."""
    from gym_deformable.tasks import BEAD_SPACING

    env.chain.set_xy(np.stack([0.3 + np.arange(env.n_beads) * 1.5 * BEAD_SPACING, np.zeros(env.n_beads)], 1))


def test_a_stretched_rope_relaxes_on_slippery_beads_and_gets_its_friction_back(
    rope_env: DeformableEnv,
) -> None:
    import pybullet as p
    from gym_deformable import robot

    physics = rope_env.chain.physics
    assert physics.relax_friction is not None  # the shipped rope relaxes
    rope_env.reset(seed=0)
    _stretched_rope(rope_env)
    assert rope_env.chain.constraint_errors().max() > 0.005
    frictions: list[float] = []
    step = p.stepSimulation

    def recording_step(*args: object, **kwargs: object) -> object:
        frictions.append(p.getDynamicsInfo(rope_env.chain.ids[5], -1, physicsClientId=rope_env.client)[1])
        return step(*args, **kwargs)

    p.stepSimulation = recording_step
    try:
        steps = robot.relax(rope_env.client, rope_env.chain)
    finally:
        p.stepSimulation = step
    assert 0 < steps <= physics.relax_max_steps and len(frictions) == steps
    assert frictions[0] == pytest.approx(physics.relax_friction / physics.table_friction)
    assert rope_env.chain.constraint_errors().max() <= physics.relax_tolerance / 2
    bead = p.getDynamicsInfo(rope_env.chain.ids[5], -1, physicsClientId=rope_env.client)
    assert bead[1] == pytest.approx(physics.bead_friction)
    assert robot.relax(rope_env.client, rope_env.chain) == 0  # nothing left stretched


def test_an_object_without_relaxation_is_left_as_it_lies(ring_env: DeformableEnv) -> None:
    from gym_deformable import robot

    assert ring_env.chain.physics.relax_friction is None
    ring_env.reset(seed=0)
    xy = ring_env.chain.xy()
    ring_env.chain.set_xy(xy.mean(0) + 1.3 * (xy - xy.mean(0)))  # the ring stretched
    before = ring_env.bead_positions()
    assert ring_env.chain.constraint_errors().max() > 0.003
    assert robot.relax(ring_env.client, ring_env.chain) == 0
    assert np.array_equal(ring_env.bead_positions(), before)


def test_settling_relaxes_what_friction_holds_stretched(monkeypatch, rope_env: DeformableEnv) -> None:
    """The arm's random moves on the rough rope table leave the chain stretched past the relaxation
    tolerance now and then; settling relaxes it, so no step ends stretched past it."""
    from gym_deformable import robot

    relaxed: list[int] = []
    relax = robot.relax

    def counting_relax(client: int, chain: object) -> int:
        relaxed.append(relax(client, chain))
        return relaxed[-1]

    monkeypatch.setattr(robot, "relax", counting_relax)
    rope_env.reset(seed=7)
    rng = np.random.default_rng(7)
    for _ in range(12):
        pos = rope_env.bead_positions()
        a = np.concatenate([pos[rng.integers(len(pos)), :2], rng.uniform(*WORKSPACE_BOUNDS.T)])
        rope_env.step(a.astype(np.float32))
        assert rope_env.chain.constraint_errors().max() <= rope_env.chain.physics.relax_tolerance
    assert any(steps > 0 for steps in relaxed)
