"""scripts/diagnose_rollouts.py: each action scored against the simulator's bead correspondence."""

import json

import numpy as np
import pytest
from conftest import load_script


def _script():
    return load_script("diagnose_rollouts")


def test_an_action_is_scored_by_the_picked_beads_rank_and_the_place_along_the_goal():
    script = _script()
    current = np.array([[0.0, 0.0], [0.01, 0.0], [0.02, 0.0], [0.03, 0.0], [0.04, 0.0]])
    goal = np.array([[0.0, 0.01], [0.01, 0.01], [0.02, 0.01], [0.03, 0.02], [0.04, 0.03]])  # errors 1,1,1,2,3
    place = np.array([0.025, 0.015])  # on the goal curve, between goal beads 2 and 3
    action = np.array([0.03, 0.001, *place])  # picks bead 3
    after = current.copy()
    after[3] = place
    record = script.action_record(current, goal, False, action, after)
    assert record["picked_rank"] == 2  # one bead (3 cm) is worse
    assert record["picked_error_cm"] == pytest.approx(2.0)
    assert record["worst_error_cm"] == pytest.approx(3.0)
    assert record["place_to_target_cm"] == pytest.approx(100 * np.hypot(0.005, 0.005))
    assert record["place_off_goal_curve_cm"] == pytest.approx(0.0, abs=1e-9)
    assert record["bead_error_after_cm"] == pytest.approx(100 * np.hypot(0.005, 0.005))
    assert record["correspondence_changed"] is False
    off = script.action_record(current, goal, False, np.array([0.03, 0.0, 0.03, 0.0]), current)
    assert off["place_off_goal_curve_cm"] == pytest.approx(100 * np.hypot(0.01, 0.01))  # nearest: goal bead 2


def test_a_ring_turned_along_itself_changes_the_correspondence():
    script = _script()
    square = np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 0.05], [0.0, 0.05]])
    turned = np.roll(square, 1, axis=0) + 0.001  # each bead now where its neighbour was
    record = script.action_record(square, square, True, np.array([0.0, 0.0, 0.0, 0.0]), turned)
    assert record["correspondence_changed"] is True
    assert record["picked_error_cm"] == pytest.approx(0.0)


def test_the_script_rolls_a_checkpoint_out_from_the_seed_given(trained, tmp_path, capsys):
    """One episode of the tiny checkpoint from seed 5: its trace is that task's, scored action by action."""
    import gymnasium as gym

    script = _script()
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "traces.json"
    script.main(
        [
            "--policy.path",
            str(ckpt),
            "--task",
            "Rope-v0",
            "--episodes",
            "1",
            "--seed",
            "5",
            "--output",
            str(out),
        ]
    )
    (episode,) = json.loads(out.read_text())
    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
    _, info = env.reset(seed=5)
    env.close()
    assert episode["seed"] == 5 and episode["distances"][0] == info["distance"]
    assert len(episode["actions"]) == len(episode["distances"]) - 1 >= 1
    assert "Rope-v0: " in capsys.readouterr().out


def test_the_script_renders_the_beads_as_asked(trained, tmp_path, monkeypatch):
    """--bead-colors hue: the episode runs in the hue env (the same task, so the same start)."""
    import gymnasium as gym

    script = _script()
    made = []
    make = gym.make

    def recording_make(*args, **kwargs):
        made.append(make(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(gym, "make", recording_make)
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "traces.json"
    script.main(
        [
            "--policy.path",
            str(ckpt),
            "--task",
            "Rope-v0",
            "--episodes",
            "1",
            "--seed",
            "5",
            "--bead-colors",
            "hue",
            "--output",
            str(out),
        ]
    )
    assert [env.unwrapped.bead_colors for env in made] == ["hue"]
    (episode,) = json.loads(out.read_text())
    plain = make("gym_deformable/Rope-v0", disable_env_checker=True)
    _, info = plain.reset(seed=5)
    plain.close()
    assert episode["distances"][0] == info["distance"]
