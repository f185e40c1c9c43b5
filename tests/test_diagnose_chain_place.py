"""scripts/diagnose_chain_place.py: every place rule measured on the states a checkpoint visits."""

from __future__ import annotations

import json

import numpy as np
from conftest import load_script
from gym_deformable import tasks


def _script():
    return load_script("diagnose_chain_place")


def test_rules_are_measured_on_the_same_states_and_beads_beat_untrained_keypoints(trained, tmp_path, capsys):
    script = _script()
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "rows.json"
    # one state from each of six tasks: a 3-step checkpoint rarely moves the rope, so later
    # states of one task would repeat its first
    argv = ["--policy.path", str(ckpt), "--episodes", "6", "--actions", "1", "--seed", "11"]
    assert script.main([*argv, "--output", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert len(rows) == 6 and {r["seed"] for r in rows} == set(range(11, 17))
    assert all(r["shape"] in tasks.ROPE_SHAPES for r in rows)
    values = {rule: np.array([r[rule] for r in rows]) for rule in script.RULES}
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in values.values())
    # a 3-step checkpoint's keypoints lie anywhere; a chain over the simulator's beads is ordered by
    # geometry too (it can cross where strokes touch) but lies on the rope
    beads = np.median(values["chain_simulator_beads"])
    assert beads < np.median(values["chain_learned_keypoints"]) and beads < 0.05
    table = capsys.readouterr().out
    assert table.count("\n| ") >= 2 and "chain_object_pixels: median cm" in table
