"""Pretraining the keypoint detector alone: output files, use by the policy, resume, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import TINY_REPO_ID
from safetensors.torch import load_file

from lerobot_graph_transporter import keypoint_pretraining as kpt
from lerobot_graph_transporter.demonstrations.generate import SIDECAR
from lerobot_graph_transporter.keypoint_pretraining import DetectorTraining, pretrain_detector
from lerobot_graph_transporter.model.keypoints import pixels_to_keypoints

SMALL = dict(steps=4, batch_size=2, width=8, checkpoint_every=2)


def test_writes_weights_and_a_report_the_policy_can_use(tmp_path, tiny_dataset, one_thread):
    from test_policy import _real_batch, small_config

    from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy

    out = tmp_path / "det.safetensors"
    report = pretrain_detector(tiny_dataset, TINY_REPO_ID, out, DetectorTraining(**SMALL), progress=False)
    saved = json.loads((tmp_path / "det.safetensors.json").read_text())
    assert saved == json.loads(json.dumps(report))
    assert 0.0 <= report["val"]["bead_coverage"] <= 1.0 and 0.0 <= report["val"]["keypoint_precision"] <= 1.0
    assert report["loss_trace"][-1][0] == 4 and report["final_loss"] > 0
    assert not (tmp_path / "det.safetensors.partial.pt").exists()

    policy = GraphTransporterPolicy(
        small_config(detector_width=8, detector_path=str(out), train_detector=False)
    )
    weights = load_file(str(out))
    assert all(torch.equal(policy.detector.state_dict()[k], v) for k, v in weights.items())
    assert not any(p.requires_grad for p in policy.detector.parameters())
    assert policy.config.observation_delta_indices is None  # frozen: no next frame needed
    batch = _real_batch(tiny_dataset, 2)
    kp, _ = policy.keypoints(batch)
    assert kp.shape == (2, 16, 2)

    # A checkpoint carries the detector in its own weights: it loads (e.g. from the Hub) where
    # the pretrained file does not exist, with identical actions.
    policy.save_pretrained(tmp_path / "ckpt")
    out.unlink()
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.detector_path == str(out)
    assert torch.equal(policy.select_action(batch), loaded.select_action(batch))
    with pytest.raises(FileNotFoundError, match="detector_path"):
        GraphTransporterPolicy(loaded.config)  # but a new training run needs the file


def test_a_detector_file_that_is_not_one_or_of_other_settings_says_what_to_change(tmp_path, caplog):
    from test_policy import small_config

    from lerobot_graph_transporter.model.keypoints import KeypointDetector
    from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy

    def policy_with(path, **settings):
        return GraphTransporterPolicy(small_config(detector_path=str(path), train_detector=False, **settings))

    detector = tmp_path / "det.safetensors"
    kpt.save_detector(KeypointDetector(16, 3, 8, 10.0), detector)
    assert policy_with(detector, detector_width=8).detector is not None
    (tmp_path / "notes.safetensors").write_text("not weights")
    for path, error, message in (
        (tmp_path, ValueError, "is a folder; give the .safetensors file itself"),
        (tmp_path / "notes.safetensors", ValueError, "is not a .safetensors file"),
        (detector, ValueError, "other settings than this policy's (num_keypoints 16, detector_width 16)"),
    ):
        with pytest.raises(error, match="detector_path") as refused:
            policy_with(path, detector_width=16)
        assert message in str(refused.value)
    # pretrain-detector's report beside the file names the flags to give
    made_with = {"settings": {"num_keypoints": 16, "width": 8}}
    (tmp_path / "det.safetensors.json").write_text(json.dumps(made_with))
    with pytest.raises(ValueError, match="train with --policy.num_keypoints=16 --policy.detector_width=8"):
        policy_with(detector, detector_width=16)
    # frozen without a file: a random detector, said
    with caplog.at_level("WARNING"):
        GraphTransporterPolicy(small_config(train_detector=False))
    assert "stays at its random initial weights" in caplog.text


def test_resumes_to_the_same_weights_after_an_interruption(tmp_path, tiny_dataset, monkeypatch, one_thread):
    settings = DetectorTraining(**SMALL)
    straight = tmp_path / "straight.safetensors"
    uninterrupted = pretrain_detector(tiny_dataset, TINY_REPO_ID, straight, settings, progress=False)

    resumed = tmp_path / "resumed.safetensors"
    original = kpt.KeypointDetector.reconstruction_loss
    calls = {"n": 0}

    def dies_on_third_step(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(kpt.KeypointDetector, "reconstruction_loss", dies_on_third_step)
    with pytest.raises(KeyboardInterrupt):
        pretrain_detector(tiny_dataset, TINY_REPO_ID, resumed, settings, progress=False)
    assert (tmp_path / "resumed.safetensors.partial.pt").exists() and not resumed.exists()
    monkeypatch.setattr(kpt.KeypointDetector, "reconstruction_loss", original)
    report = pretrain_detector(tiny_dataset, TINY_REPO_ID, resumed, settings, progress=False)

    a, b = load_file(str(straight)), load_file(str(resumed))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert report["final_loss"] == uninterrupted["final_loss"]  # its moving average resumed too
    assert report["loss_trace"] == uninterrupted["loss_trace"]

    # Done, the same run again reads its report; other settings or data are refused, not handed on.
    assert pretrain_detector(tiny_dataset, TINY_REPO_ID, resumed, settings, progress=False) == report
    longer = DetectorTraining(**{**SMALL, "steps": 6})
    with pytest.raises(ValueError, match=r"other settings: steps 4 \(asked: 6\); pretrain into another file"):
        pretrain_detector(tiny_dataset, TINY_REPO_ID, resumed, longer, progress=False)
    other = tmp_path / "other"  # other tasks (a dataset's digest reads its sidecar alone)
    sidecar = json.loads((tiny_dataset / SIDECAR).read_text())
    sidecar["episodes"] = [{**e, "seed": e["seed"] + 1} for e in sidecar["episodes"]]
    (other / SIDECAR).parent.mkdir(parents=True)
    (other / SIDECAR).write_text(json.dumps(sidecar))
    with pytest.raises(ValueError, match=f"dataset {tiny_dataset} \\(asked: {other}, other tasks\\)"):
        pretrain_detector(other, TINY_REPO_ID, resumed, settings, progress=False)
    moved = tmp_path / "moved"  # the same tasks elsewhere: the same dataset
    (moved / SIDECAR).parent.mkdir(parents=True)
    (moved / SIDECAR).write_text((tiny_dataset / SIDECAR).read_text())
    assert pretrain_detector(moved, TINY_REPO_ID, resumed, settings, progress=False) == report

    # A partial state from other settings is refused rather than silently mixed in.
    torch.save({"settings": {"steps": 1}}, tmp_path / "other.safetensors.partial.pt")
    with pytest.raises(ValueError, match="other settings"):
        pretrain_detector(
            tiny_dataset, TINY_REPO_ID, tmp_path / "other.safetensors", settings, progress=False
        )


@pytest.mark.parametrize("kwargs", [{"steps": 0}, {"lr": 0.0}, {"mask_std": -1.0}, {"batch_size": 1.5}])
def test_bad_settings_are_rejected(kwargs):
    with pytest.raises(ValueError):
        DetectorTraining(**kwargs)


def test_bad_output_name_is_rejected(tmp_path, tiny_dataset):
    with pytest.raises(ValueError, match="safetensors"):
        pretrain_detector(tiny_dataset, TINY_REPO_ID, tmp_path / "det.pt", DetectorTraining(**SMALL))


def test_command_line_prints_the_flags_to_train_with(tmp_path, tiny_dataset, capsys, one_thread):
    from lerobot_graph_transporter.cli import main

    out = tmp_path / "cli.safetensors"
    code = main(
        [
            "pretrain-detector",
            "--root",
            str(tiny_dataset),
            "--repo-id",
            TINY_REPO_ID,
            "--output",
            str(out),
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--width",
            "8",
            "--device",
            "cpu",
            "--no-progress",
        ]
    )
    text = capsys.readouterr().out
    assert code == 0 and out.exists()
    assert f"--policy.detector_path={out}" in text and "--policy.detector_width=8" in text
    with pytest.raises(SystemExit) as refused:  # while parsing, naming the flag
        main(["pretrain-detector", "--root", str(tiny_dataset), "--output", str(out), "--steps", "0"])
    assert refused.value.code == 2
    assert "argument --steps: must be >= 1, got 0" in capsys.readouterr().err


class _Placed(torch.nn.Module):
    """A detector stand-in whose keypoints for frame i are ``pixels[i]`` (row, col)."""

    inv_std = 10.0

    def __init__(self, pixels: list[list[tuple[float, float]]], size: int) -> None:
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))  # for the device the coverage reads
        self.seen = 0
        self.kp = pixels_to_keypoints(torch.tensor(pixels, dtype=torch.float32), size, size)

    def keypoints(self, images):
        out = self.kp[self.seen : self.seen + len(images)]
        self.seen += len(images)
        return out


def test_coverage_counts_beads_and_keypoints_within_one_mask_deviation():
    """Two 128 px frames, four beads each, placed by hand; the default radius is 6.4 px (0.1 of
    the half-width), so a bead 5 px from a keypoint is covered and one 8 px away is not."""
    from gym_deformable import camera
    from gym_deformable.state import pack_environment_state

    beads = np.array([(20.5, 20.5), (20.5, 25.5), (60.5, 60.5), (100.5, 100.5)])
    keypoints = [
        [(20.5, 20.5), (100.5, 106.5)],  # beads 0, 1 (5 px) and 3 (6 px): 3 of 4; both on a bead
        [(60.5, 60.5), (20.5, 33.5)],  # bead 2, and 8 px from bead 1: 1 of 4; one of two
    ]
    xy = camera.pixel_to_table(beads, image_size=128)
    state = pack_environment_state(xy, xy, is_ring=False)
    frames = kpt.Frames(torch.zeros(2, 3, 128, 128, dtype=torch.uint8), np.stack([state, state]), None, None)
    got = kpt.detector_coverage(_Placed(keypoints, 128), frames, batch_size=1)
    assert got == pytest.approx({"bead_coverage": (3 / 4 + 1 / 4) / 2, "keypoint_precision": (1 + 1 / 2) / 2})


def test_frames_pair_each_frame_with_the_next_of_its_own_episode(tiny_dataset):
    from lerobot_graph_transporter.demonstrations.generate import load_sidecar

    first = load_sidecar(tiny_dataset)["episodes"][:3]
    frames = kpt.load_frames(tiny_dataset, TINY_REPO_ID, [e["episode_index"] for e in first], progress=False)
    lengths = [e["n_actions"] for e in first]
    assert len(frames.images) == sum(lengths)
    # every frame but each episode's last is a source; its target the frame after it
    starts = np.cumsum([0, *lengths[:-1]])
    expected = [int(s) + i for s, n in zip(starts, lengths, strict=True) for i in range(n - 1)]
    assert frames.source.tolist() == expected and frames.target.tolist() == [i + 1 for i in expected]
    assert not torch.equal(frames.images[frames.source[0]], frames.images[frames.target[0]])
