"""scripts/success_by_oracle_length.py: each held-out task's length is the oracle's on its seed."""

import json

import pytest
from conftest import load_script

from lerobot_graph_transporter.demonstrations.episodes import oracle_length_at


def _script():
    return load_script("success_by_oracle_length")


def test_successes_are_counted_per_oracle_length_and_the_lengths_are_kept(tmp_path, monkeypatch):
    script = _script()
    lengths = [oracle_length_at("rope", seed) for seed in (1, 2, 3)]
    ok = {"a": [True, False, True], "b": [False, True, True]}
    groups = {}
    for label, solved in ok.items():
        path = tmp_path / f"{label}.json"
        path.write_text(json.dumps({"seed": 1, "objects": ["rope"], "rope": {"episode_successes": solved}}))
        groups[label] = script.load_group(f"{label}={path}")[1]
    cut = sorted(lengths)[1]  # two bins, both holding a task
    bins = script.parse_bins(f"0-{cut - 1},{cut}-20")
    keep = tmp_path / "lengths.json"
    table = script.length_table(groups, bins, by_shape=False, keep=keep)
    for low, high in bins:
        pick = [i for i, n in enumerate(lengths) if low <= n <= high]
        cells = [f"{sum(ok[g][i] for i in pick)} ({sum(ok[g][i] for i in pick) / len(pick):.0%})" for g in ok]
        assert f"| rope | {low}-{high} | {len(pick)} | {cells[0]} | {cells[1]} |" in table
    solved_a = [n for n, s in zip(lengths, ok["a"], strict=True) if s]
    assert f"rope, a: mean oracle actions of the tasks (count) solved {sum(solved_a) / 2:.2f} (2)" in table
    assert sorted(json.loads(keep.read_text())["lengths"].values()) == sorted(lengths)

    def no_oracle(*args, **kwargs):
        raise AssertionError("the kept lengths should have been read back")

    monkeypatch.setattr(script, "oracle_episode_at", no_oracle)
    assert script.length_table(groups, bins, by_shape=False, keep=keep) == table


def test_bad_bins_are_refused():
    script = _script()
    assert script.parse_bins("0-2,3,4-20") == [(0, 2), (3, 3), (4, 20)]
    for text in ("3-1", "0-4,4-6", "a-b"):
        with pytest.raises(ValueError):
            script.parse_bins(text)
