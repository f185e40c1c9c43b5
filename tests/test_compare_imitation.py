"""scripts/compare_imitation.py: checkpoints' imitation errors paired frame by frame, by episode."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import TINY_REPO_ID, load_script


def _script():
    return load_script("compare_imitation")


def _errors(pick: list[float], place: list[float], episodes: list[int]) -> dict:
    return {"pick": pick, "place": place, "episode": episodes, "shape": ["line"] * len(pick)}


def test_each_run_is_paired_with_the_first_on_every_object_and_error():
    episodes = [0, 0, 1, 1, 2, 2]
    reference = {"rope": _errors([0.05] * 6, [0.06] * 6, episodes)}
    closer = {"rope": _errors([0.04] * 6, [0.06] * 6, episodes)}
    rows = _script().pair_runs({"base": reference, "graph": closer}, resamples=200, seed=0)
    assert [(r["run"], r["reference"], r["object"], r["error"]) for r in rows] == [
        ("graph", "base", "rope", "e_pick"),
        ("graph", "base", "rope", "e_place"),
    ]
    assert rows[0]["difference"] == pytest.approx(-0.01) and rows[1]["difference"] == 0
    assert rows[0]["n_groups"] == 3
    other_frames = {"rope": _errors([0.04] * 6, [0.06] * 6, [0, 0, 1, 1, 3, 3])}
    with pytest.raises(ValueError, match="other frames"):
        _script().pair_runs({"base": reference, "graph": other_frames}, resamples=10, seed=0)
    with pytest.raises(ValueError, match=r"no frames of \['rope'\]"):
        _script().pair_runs({"base": reference, "graph": {}}, resamples=10, seed=0)
    one_episode = {"rope": _errors([0.05] * 2, [0.06] * 2, [7, 7])}
    with pytest.raises(ValueError, match="at least two episodes of"):
        _script().pair_runs({"base": one_episode, "graph": one_episode}, resamples=10, seed=0)


def test_imitation_caches_keep_every_frames_errors_and_measure_again_for_them(tmp_path, monkeypatch):
    from lerobot_graph_transporter.evaluation import checkpoint

    measured = []

    def fake_frame_errors(ckpt, root, repo_id, split, **kwargs):
        measured.append(split)
        return {"rope": _errors([0.1, 0.3], [0.2, 0.2], [0, 1])}

    monkeypatch.setattr(checkpoint, "frame_errors", fake_frame_errors)
    cache = tmp_path / "imitation" / "baseline.json"
    where = (tmp_path / "ckpt", tmp_path / "data", "local/x", cache)
    errors = checkpoint.imitation_errors(*where, progress=False)
    assert errors["rope"]["e_pick"] == pytest.approx(0.2) and errors["rope"]["n_frames"] == 2
    assert checkpoint.recorded_frames(cache) == fake_frame_errors(None, None, None, "test")
    measured.clear()
    checkpoint.frames_record(cache).unlink()  # a cache from before the frames were kept
    assert checkpoint.imitation_errors(*where) == errors
    assert measured == [] and checkpoint.recorded_frames(cache) is None  # reused as it is
    checkpoint.imitation_errors(*where, frames=True)
    assert measured == ["test"] and checkpoint.recorded_frames(cache)["rope"]["episode"] == [0, 1]
    checkpoint.imitation_errors(*where, frames=True)
    assert measured == ["test"]  # kept now: reused


def test_frame_errors_give_back_evaluate_imitations_means(trained, tiny_dataset):
    from lerobot_graph_transporter.evaluation.imitation import evaluate_imitation, frame_errors

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    frames = frame_errors(ckpt, tiny_dataset, TINY_REPO_ID, "test", progress=False)
    means = evaluate_imitation(ckpt, tiny_dataset, TINY_REPO_ID, "test", progress=False)
    assert set(frames) == set(means)
    for obj, f in frames.items():
        assert {len(f[k]) for k in ("pick", "place", "episode", "shape")} == {means[obj]["n_frames"]}
        assert np.mean(f["pick"]) == pytest.approx(means[obj]["e_pick"])
        assert np.mean(f["place"]) == pytest.approx(means[obj]["e_place"])
        for shape, part in means[obj]["by_shape"].items():
            mine = [e for e, s in zip(f["pick"], f["shape"], strict=True) if s == shape]
            assert np.mean(mine) == pytest.approx(part["e_pick"]) and len(mine) == part["n_frames"]


def test_main_measures_every_run_on_one_split_and_prints_each_pair(tmp_path, monkeypatch, capsys):
    script = _script()
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
    episodes = [4, 4, 5, 5, 6, 6, 7]
    made = {"a": 0.05, "b": 0.03}  # run b is 0.02 closer on every frame's pick
    calls = []

    def fake_frame_errors(path, root, repo_id, split, device, overrides):
        calls.append((path.name, split, overrides))
        e = made[path.name]
        return {obj: _errors([e] * 7, [0.06] * 7, episodes) for obj in ("rope", "ring")}

    monkeypatch.setattr(script, "frame_errors", fake_frame_errors)
    out = tmp_path / "pairs.json"
    assert (
        script.main(
            [
                f"a={tmp_path / 'a'}",
                f"b={tmp_path / 'b'}",
                f"--dataset.root={tmp_path}",
                "--dataset.repo_id=x/y",
                "--split=val",
                "--settings=b:place_source=chain",
                "--resamples=200",
                f"--output={out}",
            ]
        )
        == 0
    )
    assert [(name, split) for name, split, _ in calls] == [("a", "val"), ("b", "val")]
    assert calls[0][2] is None and calls[1][2].place_source == "chain"
    rows, printed = json.loads(out.read_text())["rows"], capsys.readouterr().out
    assert [(r["object"], r["error"]) for r in rows] == [
        ("rope", "e_pick"),
        ("rope", "e_place"),
        ("ring", "e_pick"),
        ("ring", "e_place"),
    ]
    for r in rows:
        expected = -0.02 if r["error"] == "e_pick" else 0.0
        assert r["difference"] == pytest.approx(expected) and (r["n_frames"], r["n_groups"]) == (7, 4)
        means = f"b {r['mean_a']:.4f} | a {r['mean_b']:.4f}"
        assert f"| {r['object']} | {r['error']} | {means} | {expected:+.4f} " in printed


def test_bad_runs_and_settings_are_refused_with_a_reason(tmp_path, capsys):
    main = _script().main
    flags = [f"--dataset.root={tmp_path}", "--dataset.repo_id=x/y"]
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path}"])  # one run
    assert "at least two runs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path}", f"a={tmp_path}"])  # one label twice
    assert "its own label" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path / 'missing'}", f"b={tmp_path}"])
    assert "is not a checkpoint folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path}", f"b={tmp_path}", "--settings=c:place_source=chain"])
    assert "runs not given" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path}", f"b={tmp_path}", "--settings=a:colour=red"])
    assert "unknown inference setting" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*flags, f"a={tmp_path}", f"b={tmp_path}", "--resamples=0"])
    assert "--resamples must be >= 1" in capsys.readouterr().err


def test_frame_errors_measure_each_point_against_the_oracles_own(tiny_dataset, monkeypatch):
    """A stand-in policy that picks where the oracle places and places where it picks: each
    frame's e_pick and e_place are then the pick-to-place distance over the image diagonal,
    worked out here in metres (0.48 m over 128 px) rather than through the metric's code."""
    from types import SimpleNamespace

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_graph_transporter.demonstrations.generate import episodes_of
    from lerobot_graph_transporter.evaluation import imitation

    class Swapped:
        config = SimpleNamespace(image_key="observation.images.top")

        def select_action(self, batch):
            return torch.cat([batch["action"][:, 2:], batch["action"][:, :2]], dim=1)

    monkeypatch.setattr(imitation, "load_policy", lambda *a, **k: (Swapped(), lambda b: b, None))
    frames = imitation.frame_errors("no checkpoint", tiny_dataset, TINY_REPO_ID, "test", progress=False)
    test = episodes_of(tiny_dataset, "test")
    rows = LeRobotDataset(TINY_REPO_ID, root=tiny_dataset, episodes=test).hf_dataset
    actions = np.stack([np.asarray(a, dtype=np.float64) for a in rows["action"]])
    expected = np.linalg.norm(actions[:, :2] - actions[:, 2:], axis=1) / (0.48 / 128) / np.hypot(128, 128)
    episode = np.asarray([int(e) for e in rows["episode_index"]])
    assert sum(len(f["pick"]) for f in frames.values()) == len(expected) and expected.min() > 0.01
    for f in frames.values():
        mine = expected[np.isin(episode, f["episode"])]  # the object's frames, in the dataset's order
        assert f["pick"] == pytest.approx(mine.tolist(), abs=1e-6)
        assert f["place"] == pytest.approx(mine.tolist(), abs=1e-6)
