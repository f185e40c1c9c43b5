"""Output paths and devices refused while the arguments are parsed, before any slow work."""

from __future__ import annotations

import argparse
import errno
import os
from pathlib import Path

import pytest

from lerobot_graph_transporter import argument_types, cli
from lerobot_graph_transporter.argument_types import (
    device_name,
    new_folder,
    output_file,
    output_folder,
    positive_float,
    positive_int,
)


def _refused(parse, text: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as refused:
        parse(text)
    return str(refused.value)


def test_an_output_folder_may_exist_or_be_made_but_not_be_or_sit_under_a_file(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert output_folder(str(tmp_path)) == tmp_path
    assert output_folder(str(tmp_path / "new" / "deeper")) == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not made
    assert _refused(output_folder, str(afile)) == f"{afile} is a file; give a folder"
    assert "afile is a file, not a folder" in _refused(output_folder, str(afile / "sub" / "d"))


def test_a_new_folder_must_not_exist_and_merge_refuses_one_before_importing(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert new_folder(str(tmp_path / "new" / "deeper")) == tmp_path / "new" / "deeper"
    assert _refused(new_folder, str(tmp_path)) == f"{tmp_path} exists; give a new folder"
    assert "afile is a file, not a folder" in _refused(new_folder, str(afile / "d"))
    with pytest.raises(SystemExit) as exited:
        cli.main(["merge", "a", "b", "--root", str(tmp_path)])
    assert exited.value.code == 2
    assert f"--root: {tmp_path} exists; give a new folder" in capsys.readouterr().err


def test_an_output_file_needs_its_suffix_a_file_name_and_a_folder_that_can_be_made(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert output_file()(str(afile)) == afile  # replaced when written
    assert (
        output_file(".safetensors")(str(tmp_path / "a" / "d.safetensors")) == tmp_path / "a" / "d.safetensors"
    )
    assert "must end in .safetensors" in _refused(output_file(".safetensors"), str(tmp_path / "d.txt"))
    assert _refused(output_file(), str(tmp_path)) == f"{tmp_path} is a folder; give a file name"
    assert "afile is a file, not a folder" in _refused(output_file(), str(afile / "x.json"))


def test_an_output_under_a_folder_this_user_cannot_write_is_refused(tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access  # root may write anywhere, so the check's answer is faked for one folder
    monkeypatch.setattr(os, "access", lambda p, mode: Path(p) != locked and real_access(p, mode))
    assert f"{locked} is not writable" in _refused(output_folder, str(locked / "run"))
    assert _refused(output_folder, str(locked)) == f"folder {locked} is not writable"
    assert f"{locked} is not writable" in _refused(output_file(), str(locked / "x.json"))


def test_counts_and_rates_are_refused_naming_the_flag(tmp_path, capsys):
    assert positive_int("3") == 3
    assert positive_float("1e-3") == 1e-3
    assert _refused(positive_int, "0") == "must be >= 1, got 0"
    assert _refused(positive_int, "2.5") == "'2.5' is not an integer"
    assert _refused(positive_float, "-1") == "must be > 0, got -1.0"
    assert _refused(positive_float, "nan") == "must be > 0, got nan"
    output = str(tmp_path / "d.safetensors")
    for flag, value in (("--lr", "0"), ("--mask-std", "0"), ("--width", "0"), ("--num-keypoints", "-2")):
        with pytest.raises(SystemExit):
            cli.main(["pretrain-detector", "--output", output, flag, value])
        assert f"error: argument {flag}: must be" in capsys.readouterr().err


def test_device_names_are_lerobots(monkeypatch):
    for name in ("cpu", "cuda", "cuda:1", "mps", "xpu"):
        assert device_name(name) == name
    for name in ("gpu", "cuda:x", "CPU", ""):
        assert "use cpu, cuda, cuda:N, mps or xpu" in _refused(device_name, name)
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match="CUDA is not available"):
        argument_types.check_device("cuda:0")
    argument_types.check_device("cpu")


def test_commands_refuse_an_unwritable_output_and_an_absent_device_before_any_work(
    tmp_path, capsys, monkeypatch
):
    afile = tmp_path / "afile"
    afile.write_text("")
    measured = []
    monkeypatch.setattr(
        "lerobot_graph_transporter.evaluation.imitation.evaluate_imitation",
        lambda *a, **k: measured.append(a),
    )
    imitation = ["imitation", "--policy.path=x", "--dataset.root=y"]
    for argv, message in (
        ([*imitation, f"--output={afile / 'e.json'}"], "argument --output: cannot create file"),
        (["export-detector", "--policy.path=x", f"--output={tmp_path}"], "must end in .safetensors"),
        (["generate", "--root", str(afile)], "argument --root: "),
        (["evaluate", "--policy.path=x", "--no-imitation", f"--output-dir={afile}"], "--output-dir: "),
        (["demo", f"--output-dir={afile / 'run'}"], "--output-dir: cannot create folder"),
        ([*imitation, "--device=gpu"], "argument --device: unknown device 'gpu'"),
    ):
        with pytest.raises(SystemExit) as stopped:
            cli.main(argv)
        assert stopped.value.code == 2 and message in capsys.readouterr().err, argv
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert cli.main([*imitation, "--device=cuda"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err and measured == []
    monkeypatch.setattr(
        "lerobot_graph_transporter.keypoint_pretraining.pretrain_detector", lambda *a, **k: measured.append(a)
    )
    assert cli.main(["pretrain-detector", f"--output={tmp_path / 'd.safetensors'}", "--device=cuda"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err and measured == []


def test_an_os_error_mid_command_is_one_line_naming_the_file(monkeypatch, capsys):
    def full_disk(args):
        raise OSError(errno.ENOSPC, "No space left on device", "/data/run/frames.parquet")

    monkeypatch.setitem(cli.COMMANDS, "episodes", full_disk)
    assert cli.main(["episodes"]) == 2
    err = capsys.readouterr().err
    assert err == "graph-transporter episodes: error: /data/run/frames.parquet: No space left on device\n"
