"""scripts/diagnose_chain_place.py: every place rule measured on the states a checkpoint visits."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
from gym_deformable import tasks

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "diagnose_chain_place.py"


def _script():
    spec = importlib.util.spec_from_file_location("diagnose_chain_place", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rules_are_measured_on_the_same_states_and_exact_beads_place_best(trained, tmp_path, capsys):
    script = _script()
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "rows.json"
    argv = ["--policy.path", str(ckpt), "--episodes", "2", "--actions", "3", "--seed", "11"]
    assert script.main([*argv, "--output", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert 2 <= len(rows) <= 6 and {r["seed"] for r in rows} <= {11, 12}
    assert all(r["shape"] in tasks.ROPE_SHAPES for r in rows)
    values = {rule: np.array([r[rule] for r in rows]) for rule in script.RULES}
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in values.values())
    # a 3-step checkpoint places anywhere; the chain over the simulator's beads is near exact
    assert np.median(values["chain_simulator_beads"]) < 0.5 * np.median(values["policy"])
    table = capsys.readouterr().out
    assert table.count("\n| ") >= 2 and "chain_object_pixels: median cm" in table
