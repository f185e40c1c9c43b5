"""Correspondence, distance and Algorithm 1 on hand-made configurations (no physics)."""

from __future__ import annotations

import numpy as np
import pytest
from gym_deformable.camera import SUCCESS_THRESHOLD_M
from gym_deformable.oracle import (
    best_correspondence,
    configuration_distance,
    is_success,
    oracle_action,
)
from gym_deformable.tasks import (
    BEAD_SPACING,
    RING_SHAPES,
    ROPE_SHAPES,
    inside_workspace,
    place_randomly,
    ring_template,
    rope_template,
    sample_task,
)


def _ring() -> np.ndarray:
    return ring_template("circle") + np.array([0.4, 0.0])


def _rope() -> np.ndarray:
    return rope_template("V") + np.array([0.4, 0.0])


def test_reversed_rope_is_solved() -> None:
    goal = _rope()
    assert configuration_distance(goal[::-1], goal, False) == pytest.approx(0.0, abs=1e-12)
    assert np.array_equal(best_correspondence(goal[::-1], goal, False), np.arange(24)[::-1])
    assert is_success(goal[::-1], goal, False)


def test_shifted_and_reversed_ring_is_solved() -> None:
    goal = _ring()
    for cur in (np.roll(goal, 1, axis=0), np.roll(goal[::-1], 5, axis=0)):
        assert configuration_distance(cur, goal, True) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(cur[best_correspondence(cur, goal, True)], goal)
    # A rope gets no cyclic shifts: a shifted rope is not the same configuration.
    rope = _rope()
    assert configuration_distance(np.roll(rope, 1, axis=0), rope, False) > 0.005


def test_displacements_are_not_solved() -> None:
    goal = _rope()
    assert not is_success(goal + np.array([0.05, 0.0]), goal, False)
    assert configuration_distance(goal + [0.0, 0.03], goal, False) == pytest.approx(0.03)
    # The paper's metric is a mean: one bead 5 cm off moves it by 5 cm / n only.
    one = goal.copy()
    one[7] += [0.05, 0.0]
    assert configuration_distance(one, goal, False) == pytest.approx(0.05 / 24)
    ring = _ring()
    bent = ring.copy()
    bent[:16] += [0.0, 0.05]
    assert not is_success(bent, ring, True)
    assert SUCCESS_THRESHOLD_M == pytest.approx(0.01644)


def test_oracle_moves_worst_bead_to_its_target() -> None:
    goal = _ring()
    cur = np.roll(goal, 3, axis=0).copy()
    perm = best_correspondence(cur, goal, True)
    cur[perm[10]] += [0.06, -0.02]
    pick, place = oracle_action(cur, goal, True)
    np.testing.assert_allclose(pick, cur[perm[10]])
    np.testing.assert_allclose(place, goal[10])


def test_templates_are_spaced_at_rest_length() -> None:
    rng = np.random.default_rng(0)
    for shape in ROPE_SHAPES:
        xy = rope_template(shape)
        d = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        np.testing.assert_allclose(d, BEAD_SPACING, rtol=2e-3)
        assert inside_workspace(place_randomly(rng, xy, 0.04), 0.04)
    for shape in RING_SHAPES:
        xy = ring_template(shape)
        d = np.linalg.norm(np.diff(xy, axis=0, append=xy[:1]), axis=1)
        np.testing.assert_allclose(d, BEAD_SPACING, rtol=2e-3)
    # Shapes really differ: L / V / N are not lines.
    line = rope_template("line")
    for shape in ("L", "V", "N"):
        assert configuration_distance(rope_template(shape), line, False) > 0.02


def _arm_angle(template: np.ndarray) -> float:
    first, last = template[0] - template[1], template[-1] - template[-2]
    return float(np.degrees(np.arccos(first @ last / np.linalg.norm(first) / np.linalg.norm(last))))


def test_goal_templates_have_their_corners():
    assert _arm_angle(rope_template("V")) == pytest.approx(60.0)
    assert _arm_angle(rope_template("L")) == pytest.approx(90.0)
    assert _arm_angle(rope_template("line")) == pytest.approx(180.0)


def test_task_draws_rotate_crumple_and_move_as_documented():
    """300 rope and 300 ring draws: goals turned by multiples of pi / 16 (all 16 line
    directions seen) inside the workspace's margin; random goals perturbed 1 to 3 times, the
    others not; starts crumpled 6 to 16 times, a moved ring's half that and moved 4 to 8 cm."""
    rng = np.random.default_rng(0)
    directions, goal_moves, moved_offsets = set(), set(), []
    for is_ring in (False, True):
        for _ in range(300):
            plan = sample_task(rng, is_ring)
            assert inside_workspace(plan.goal_template, margin=0.04 - 1e-9)
            if plan.shape == "line":
                d = plan.goal_template[-1] - plan.goal_template[0]
                k = np.arctan2(d[1], d[0]) % np.pi / (np.pi / 16)
                assert k == pytest.approx(round(k), abs=1e-6)
                directions.add(round(k) % 16)
            assert (plan.goal_perturbations > 0) is (plan.shape == "random")
            if plan.shape == "random":
                goal_moves.add(plan.goal_perturbations)
            if plan.shape == "moved":
                assert 3 <= plan.n_perturbations <= 8
                moved_offsets.append(np.linalg.norm(plan.start_offset))
            else:
                assert 6 <= plan.n_perturbations <= 16 and not plan.start_offset.any()
    assert directions == set(range(16)) and goal_moves == {1, 2, 3}
    assert moved_offsets and 0.04 <= min(moved_offsets) and max(moved_offsets) <= 0.08
