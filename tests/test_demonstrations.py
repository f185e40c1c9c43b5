"""Demonstration generation: content, bookkeeping, resume, determinism, replay, bad arguments."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from conftest import TINY_REPO_ID
from gym_deformable import camera
from gym_deformable.state import ENV_STATE_DIM, unpack_environment_state

from lerobot_graph_transporter.cli import main as cli_main
from lerobot_graph_transporter.demonstrations import generate as generate_mod
from lerobot_graph_transporter.demonstrations.generate import (
    SIDECAR,
    episode_goal_shapes,
    episodes_of,
    generate,
    load_sidecar,
    staging_dir,
)
from lerobot_graph_transporter.demonstrations.plan import GenerationPlan


def _load(root):
    return _load_as(root, TINY_REPO_ID)


def _load_as(root, repo_id):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def test_features_dtypes_and_shapes(tiny_dataset):
    ds = _load(tiny_dataset)
    assert ds.num_episodes == 6
    assert ds.meta.features["observation.images.top"]["dtype"] == "image"
    item = ds[0]
    size = camera.IMAGE_SIZE
    assert item["observation.images.top"].shape == (3, size, size)
    assert item["observation.images.goal"].shape == (3, size, size)
    assert item["observation.images.top"].dtype == torch.float32
    assert 0.0 <= item["observation.images.top"].min() and item["observation.images.top"].max() <= 1.0
    assert item["observation.environment_state"].shape == (ENV_STATE_DIM,)
    assert item["action"].shape == (4,)
    assert item["task"] in (
        "rearrange the rope to match the goal image",
        "rearrange the rope ring to match the goal image",
    )


def test_actions_inside_the_image_and_on_the_object(tiny_dataset):
    ds = _load(tiny_dataset)
    actions = torch.stack([ds[i]["action"] for i in range(len(ds))]).numpy()
    rc = camera.table_to_pixel(actions.reshape(-1, 2))
    assert np.all(rc >= 0) and np.all(rc < camera.IMAGE_SIZE)
    # the pick is a bead of the current configuration
    item = ds[0]
    current, _, _ = unpack_environment_state(item["observation.environment_state"].numpy())
    pick = item["action"].numpy()[:2]
    assert np.min(np.linalg.norm(current - pick, axis=1)) < 0.01


def test_goal_image_constant_within_episode(tiny_dataset):
    ds = _load(tiny_dataset)
    ep = ds.meta.episodes[0]
    a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"]) - 1
    assert b > a
    assert torch.equal(ds[a]["observation.images.goal"], ds[b]["observation.images.goal"])
    assert not torch.equal(ds[a]["observation.images.top"], ds[b]["observation.images.top"])


def test_split_bookkeeping(tiny_dataset, tiny_plan):
    sidecar = load_sidecar(tiny_dataset)
    assert sidecar["plan"] == tiny_plan.to_json()
    episodes = sidecar["episodes"]
    assert [e["episode_index"] for e in episodes] == list(range(6))
    for obj in ("rope", "ring"):
        assert sorted(e["split"] for e in episodes if e["object"] == obj) == [
            "test",
            "train",
            "val",
        ]
    info = json.loads((tiny_dataset / "meta" / "info.json").read_text())
    assert info["splits"] == {"train": "0:2", "val": "2:4", "test": "4:6"}
    assert episodes_of(tiny_dataset, "train") == [0, 1]
    assert episodes_of(tiny_dataset, "test", "ring") == [
        e["episode_index"] for e in episodes if e["split"] == "test" and e["object"] == "ring"
    ]
    lengths = [e["n_actions"] for e in episodes]
    ds = _load(tiny_dataset)
    assert sum(lengths) == len(ds)
    assert (tiny_dataset / "sequence_lengths.png").stat().st_size > 1000
    assert "| rope |" in (tiny_dataset / "sequence_lengths.md").read_text()


def test_episodes_command_refuses_an_empty_selection(tiny_dataset, tmp_path, capsys):
    """An empty list would reach lerobot-train as --dataset.episodes=[]."""
    from lerobot_graph_transporter import cli
    from lerobot_graph_transporter.demonstrations.generate import SIDECAR

    assert cli.main(["episodes", "--root", str(tiny_dataset), "--split", "test", "--object", "ring"]) == 0
    assert json.loads(capsys.readouterr().out) == episodes_of(tiny_dataset, "test", "ring")

    sidecar = load_sidecar(tiny_dataset)
    sidecar["episodes"] = [e for e in sidecar["episodes"] if e["split"] != "test"]
    (tmp_path / SIDECAR).parent.mkdir(parents=True)
    (tmp_path / SIDECAR).write_text(json.dumps(sidecar))
    assert cli.main(["episodes", "--root", str(tmp_path), "--split", "test"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "has no episodes for --split test (episodes it holds: train ring: 1, train rope: 1" in captured.err


def test_a_dataset_edited_after_generate_is_refused_rather_than_misread(tiny_dataset, tmp_path, capsys):
    """LeRobot's episode deletion (lerobot-edit-dataset) writes a dataset without our file; with
    the file put back, every later episode would be read under the task and split of another."""
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    edited = tmp_path / "edited"
    source = LeRobotDataset(TINY_REPO_ID, root=tiny_dataset, video_backend="pyav")
    delete_episodes(source, [0], output_dir=edited, repo_id="local/edited")
    assert cli_main(["episodes", "--root", str(edited), "--split", "train"]) == 2
    assert "is not a dataset made by `graph-transporter generate`" in capsys.readouterr().err
    shutil.copy(tiny_dataset / SIDECAR, edited / SIDECAR)
    n = len(load_sidecar(tiny_dataset)["episodes"])
    assert cli_main(["episodes", "--root", str(edited), "--split", "train"]) == 2
    err = capsys.readouterr().err
    assert f"describes {n} episodes but {edited} holds {n - 1}: the dataset was changed" in err


def test_replay_reproduces_recorded_images(tiny_dataset):
    from gym_deformable.env import DeformableEnv
    from gym_deformable.state import pack_environment_state

    ds = _load(tiny_dataset)
    episode = load_sidecar(tiny_dataset)["episodes"][1]
    ep = ds.meta.episodes[episode["episode_index"]]
    start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
    env = DeformableEnv(object=episode["object"])
    obs, _ = env.reset(seed=episode["seed"])
    for i in range(start, stop):
        recorded = (ds[i]["observation.images.top"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert np.array_equal(obs["pixels"]["top"], recorded), f"frame {i - start} differs"
        # the state recorded with a frame is the one its image shows, goal beside it
        state = ds[i]["observation.environment_state"].numpy()
        assert np.allclose(state, obs["environment_state"], atol=1e-6), f"frame {i - start}'s state"
        assert np.allclose(state, pack_environment_state(env.chain.xy(), env.goal_xy, env.is_ring), atol=1e-6)
        obs, _, _, _, info = env.step(ds[i]["action"].numpy())
    assert info["is_success"]
    env.close()


def test_each_episode_records_its_goal_shape(tiny_dataset, tmp_path):
    """The sidecar's goal shape of every episode is the env's draw on its seed; a sidecar without
    them (generated before) gets the same back from the env, split by split."""
    from gym_deformable.env import DeformableEnv

    episodes = load_sidecar(tiny_dataset)["episodes"]
    envs = {obj: DeformableEnv(object=obj) for obj in ("rope", "ring")}
    for e in episodes:
        envs[e["object"]].reset(seed=e["seed"])
        assert e["goal_shape"] == envs[e["object"]].task_plan.shape
    for env in envs.values():
        env.close()
    recorded = episode_goal_shapes(tiny_dataset)
    assert recorded == {e["episode_index"]: e["goal_shape"] for e in episodes}
    old = tmp_path / "old"
    (old / SIDECAR).parent.mkdir(parents=True)
    sidecar = load_sidecar(tiny_dataset)
    for e in sidecar["episodes"]:
        del e["goal_shape"]
    (old / SIDECAR).write_text(json.dumps(sidecar))
    test = {e["episode_index"] for e in episodes if e["split"] == "test"}
    assert episode_goal_shapes(old, "test") == {i: recorded[i] for i in test}


def test_goal_shapes_make_a_dataset_of_those_goals_alone(tmp_path):
    """`generate --goal-shapes N`: every episode's goal is an N (its goal image is the N env's on
    the episode's seed, not the usual env's), the plan and the dataset card say so."""
    from gym_deformable.env import DeformableEnv

    from lerobot_graph_transporter.hub import dataset_card_kwargs

    root = tmp_path / "n_goals"
    args = [
        "generate",
        "--root",
        str(root),
        "--repo-id",
        "test/n_goals",
        "--objects",
        "rope",
        "--goal-shapes",
        "N",
        "--tasks-per-object",
        "2",
        "--val-fraction",
        "0",
        "--test-fraction",
        "0",
        "--seed",
        "5",
        "--no-progress",
    ]
    assert cli_main(args) == 0
    sidecar = load_sidecar(root)
    assert sidecar["plan"]["goal_shapes"] == ["N"]
    ds = _load_as(root, "test/n_goals")
    shaped, usual = DeformableEnv("rope", goal_shapes=["N"]), DeformableEnv("rope")
    for episode in sidecar["episodes"]:
        first = int(ds.meta.episodes[episode["episode_index"]]["dataset_from_index"])
        goal = (ds[first]["observation.images.goal"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        obs, _ = shaped.reset(seed=episode["seed"])
        assert shaped.task_plan.shape == "N" and np.array_equal(obs["pixels"]["goal"], goal)
        obs, _ = usual.reset(seed=episode["seed"])
        assert not np.array_equal(obs["pixels"]["goal"], goal)
    shaped.close()
    usual.close()
    assert [e["goal_shape"] for e in sidecar["episodes"]] == ["N", "N"]
    # a sidecar from before episodes kept their shape: drawn again with the plan's shapes
    for e in sidecar["episodes"]:
        del e["goal_shape"]
    (root / SIDECAR).write_text(json.dumps(sidecar))
    assert episode_goal_shapes(root) == {0: "N", 1: "N"}
    assert "--objects rope --goal-shapes N" in json.dumps(dataset_card_kwargs(root))
    assert cli_main(args) == 0  # the same command again: complete, nothing redone


def test_interrupted_run_resumes_to_the_same_dataset(tmp_path, monkeypatch, capsys, tiny_dataset, tiny_plan):
    from gym_deformable.fingerprint import simulation_fingerprint

    root = tmp_path / "resumed"
    real = generate_mod.run_task
    calls = {"n": 0}

    def flaky(task, max_actions=20, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(task, max_actions, **kwargs)

    monkeypatch.setattr(generate_mod, "run_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        generate(root, TINY_REPO_ID, tiny_plan, workers=1, progress=False)
    assert not (root / SIDECAR).exists()
    assert len(list(staging_dir(root).glob("task_*.npz"))) == 3
    # the first three tasks as if simulated by another build: the resumed run says so and the
    # dataset lists both builds
    builds = staging_dir(root) / generate_mod.FINGERPRINTS_FILE
    assert builds.read_text().split() == [simulation_fingerprint()]
    builds.write_text("0" * 16 + "\n")
    capsys.readouterr()
    monkeypatch.setattr(generate_mod, "run_task", real)
    report = generate(root, TINY_REPO_ID, tiny_plan, workers=1, progress=False)
    assert report.kept == 6
    assert "the 3 tasks already in" in capsys.readouterr().err
    assert load_sidecar(root)["simulation_fingerprints"] == ["0" * 16, simulation_fingerprint()]
    assert load_sidecar(tiny_dataset)["simulation_fingerprints"] == [simulation_fingerprint()]
    # same plan, same seed: same episodes as the uninterrupted 2-worker run, no duplicates
    a, b = load_sidecar(root)["episodes"], load_sidecar(tiny_dataset)["episodes"]
    assert [(e["task_index"], e["seed"], e["n_actions"]) for e in a] == [
        (e["task_index"], e["seed"], e["n_actions"]) for e in b
    ]
    da, db = _load(root), _load(tiny_dataset)
    assert len(da) == len(db)
    for i in range(len(da)):
        assert torch.equal(da[i]["action"], db[i]["action"])
    # a second run of the finished command does nothing
    again = generate(root, TINY_REPO_ID, tiny_plan, workers=1, progress=False)
    assert again.already_complete


def test_killed_generator_resumes(tmp_path):
    root = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "lerobot_graph_transporter.cli",
        "generate",
        "--root",
        str(root),
        "--repo-id",
        TINY_REPO_ID,
        "--tasks-per-object",
        "3",
        "--objects",
        "rope",
        "--seed",
        "5",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    staging = staging_dir(root)
    deadline = time.time() + 120
    while time.time() < deadline and not list(staging.glob("task_*.npz")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (root / SIDECAR).exists(), "generation finished before it could be killed"
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "episodes kept: 3" in run.stdout
    assert len(load_sidecar(root)["episodes"]) == 3


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks-per-object", "0"], "tasks-per-object"),
        (["--objects", "cloth"], "invalid choice"),
        (["--workers", "0"], "workers"),
        (["--repo-id", "no-slash"], "repo-id"),
        (["--task-range", "9:3"], "task-range"),
        (["--private"], "--private applies to the upload"),
    ],
)
def test_bad_arguments_fail_before_any_work(tmp_path, capsys, args, message):
    root = tmp_path / "bad"
    try:
        code = cli_main(["generate", "--root", str(root), "--no-progress", *args])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not root.exists() and not staging_dir(root).exists()


def test_a_plan_too_small_for_held_out_splits_says_so_before_generating(tmp_path, capsys, monkeypatch):
    def stop(*args, **kwargs):
        raise ValueError("stopped before generating")

    monkeypatch.setattr("lerobot_graph_transporter.demonstrations.generate.generate", stop)
    for per_object, fractions, note in (
        ("2", [], "--tasks-per-object 2 leaves no task for the val and test split"),
        ("1", ["--val-fraction", "0"], "--tasks-per-object 1 leaves no task for the test split"),
        ("3", [], None),
    ):
        argv = ["generate", "--root", str(tmp_path / "d"), "--tasks-per-object", per_object, *fractions]
        assert cli_main(argv) == 2
        err = capsys.readouterr().err
        assert "stopped before generating" in err and (note in err if note else "note:" not in err), err


def test_root_with_a_different_dataset_is_refused(tiny_dataset, tmp_path, capsys):
    code = cli_main(
        [
            "generate",
            "--root",
            str(tiny_dataset),
            "--repo-id",
            TINY_REPO_ID,
            "--tasks-per-object",
            "4",
            "--seed",
            "123",
            "--no-progress",
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "other settings" in err or "different settings" in err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "something.txt").write_text("not a dataset")
    assert cli_main(["generate", "--root", str(foreign), "--no-progress"]) == 2
    assert (foreign / "something.txt").exists()


def test_plan_stored_beside_staging_is_checked(tmp_path):
    root = tmp_path / "x"
    staging_dir(root).mkdir(parents=True)
    GenerationPlan(tasks_per_object=2, seed=1).save(staging_dir(root) / "plan.json")
    with pytest.raises(ValueError, match="different settings"):
        generate(root, TINY_REPO_ID, GenerationPlan(tasks_per_object=2, seed=2), progress=False)


def test_shards_merge_with_lerobots_aggregation(tmp_path, tiny_plan, tiny_dataset):
    a, b = tmp_path / "shard0", tmp_path / "shard1"
    generate(a, TINY_REPO_ID, tiny_plan, workers=1, task_range="0:2", progress=False)
    generate(b, TINY_REPO_ID, tiny_plan, workers=1, task_range="2:6", progress=False)
    merged = tmp_path / "merged"
    assert cli_main(["merge", str(a), str(b), "--root", str(merged), "--repo-id", "test/merged"]) == 0
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds, whole = LeRobotDataset("test/merged", root=merged), _load(tiny_dataset)
    assert ds.num_episodes == 6 and len(ds) == len(whole)
    for i in range(len(ds)):
        assert torch.equal(ds[i]["action"], whole[i]["action"])
    assert episodes_of(merged, "train") == episodes_of(tiny_dataset, "train")
    # shards of two builds: the merged dataset lists both, once each
    sidecar_b = json.loads((b / SIDECAR).read_text())
    sidecar_b["simulation_fingerprints"] = ["f" * 16, *sidecar_b["simulation_fingerprints"]]
    (b / SIDECAR).write_text(json.dumps(sidecar_b))
    two = tmp_path / "merged_two_builds"
    assert cli_main(["merge", str(a), str(b), "--root", str(two), "--repo-id", "test/two"]) == 0
    assert load_sidecar(two)["simulation_fingerprints"] == [
        *load_sidecar(a)["simulation_fingerprints"],
        "f" * 16,
    ]
    from lerobot_graph_transporter.demonstrations.generate import merge

    overlapping = tmp_path / "shard_overlap"
    generate(overlapping, TINY_REPO_ID, tiny_plan, workers=1, task_range="1:2", progress=False)
    with pytest.raises(ValueError, match="overlap"):
        merge([a, overlapping], tmp_path / "again", "test/again")
    # a merge of a merge keeps each episode's own source (so its plan, its goal shapes) and sees
    # an overlap inside the merged input
    from dataclasses import replace

    n_goals = tmp_path / "n_goals"
    generate(
        n_goals,
        TINY_REPO_ID,
        replace(tiny_plan, tasks_per_object=4, objects=("rope",), goal_shapes=("N",), seed=9),
        workers=1,
        task_range="3:4",  # starts after, ends inside, the other inputs' tasks 0 to 6
        progress=False,
    )
    again = tmp_path / "merged_again"
    merge([merged, n_goals], again, "test/merged_again")
    sidecar = load_sidecar(again)
    assert sidecar["task_range"] == [0, 6]
    assert [s["root"] for s in sidecar["sources"]] == [str(a), str(b), str(n_goals)]
    inputs = [load_sidecar(p) for p in (a, b, n_goals)]
    originals = [e for c in inputs for e in c["episodes"]]
    sizes = [len(c["episodes"]) for c in inputs]
    assert [e["source"] for e in sidecar["episodes"]] == [k for k, n in enumerate(sizes) for _ in range(n)]
    assert [e["seed"] for e in sidecar["episodes"]] == [e["seed"] for e in originals]
    for e in sidecar["episodes"]:
        del e["goal_shape"]  # as datasets generated before episodes kept it: drawn with their plans
    (again / SIDECAR).write_text(json.dumps(sidecar))
    assert episode_goal_shapes(again) == {i: e["goal_shape"] for i, e in enumerate(originals)}
    assert originals[-1]["goal_shape"] == "N" and inputs[2]["plan"]["goal_shapes"] == ["N"]
    with pytest.raises(ValueError, match="overlap"):
        merge([merged, overlapping], tmp_path / "overlap_inside", "test/overlap_inside")


def test_episodes_into_a_closed_pipe_exits_quietly(tiny_dataset):
    """``graph-transporter episodes ... | head`` closes the pipe early: no traceback, the shell's
    usual status for SIGPIPE (141), as other command-line tools."""
    child = subprocess.Popen(
        [sys.executable, "-m", "lerobot_graph_transporter.cli", "episodes", "--root", str(tiny_dataset)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    child.stdout.close()  # the reader goes away before the command has imported, let alone printed
    err = child.stderr.read().decode()
    assert child.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipeError" not in err


def test_oracle_length_at_is_the_oracles_episode_length_on_that_task():
    """The held-out task's length is the oracle's episode on the very draw (none replaced), and a
    budget one action short of it reads as not solved."""
    from lerobot_graph_transporter.demonstrations.episodes import oracle_length_at, run_task
    from lerobot_graph_transporter.demonstrations.plan import TaskSpec

    lengths = []
    for seed in (1, 2):
        episode = run_task(TaskSpec(0, "rope", "train", seed))
        assert (episode.skipped, episode.dropped) == (0, 0)  # the first draw kept: the same task
        assert oracle_length_at("rope", seed) == episode.n_actions
        assert oracle_length_at("rope", seed, max_actions=episode.n_actions - 1) is None
        lengths.append(episode.n_actions)
    assert len(set(lengths)) == 2  # two tasks of different lengths: not one constant


def test_hue_beads_make_the_same_episodes_in_other_colours(tmp_path, tiny_dataset):
    """`generate --bead-colors hue`: the tiny dataset's tasks, actions and states bit for bit (the
    same physics and oracle), only the images differ, and in many hues rather than one; the
    plan says so, `evaluate` reads it back, and `merge` refuses to mix the two kinds."""
    import colorsys

    from lerobot_graph_transporter.demonstrations.generate import dataset_bead_colors, merge

    root = tmp_path / "hue"
    args = [
        "generate",
        "--root",
        str(root),
        "--repo-id",
        TINY_REPO_ID,
        "--tasks-per-object",
        "3",
        "--seed",
        "123",
        "--bead-colors",
        "hue",
        "--workers",
        "2",
        "--no-progress",
    ]
    assert cli_main(args) == 0
    sidecar = load_sidecar(root)
    assert sidecar["plan"]["bead_colors"] == "hue" and "bead_colors" not in load_sidecar(tiny_dataset)["plan"]
    assert dataset_bead_colors(root) == "hue" and dataset_bead_colors(tiny_dataset) == "uniform"
    usual = load_sidecar(tiny_dataset)["episodes"]
    hue, plain = _load(root), _load(tiny_dataset)

    def hues(image) -> int:
        pixels = image.permute(1, 2, 0).reshape(-1, 3).numpy()
        bead = pixels[pixels.max(1) - pixels.min(1) > 0.3]
        return len({round(colorsys.rgb_to_hsv(*p)[0] * 8) % 8 for p in bead})

    def tasks(episodes) -> list[tuple[str, int]]:
        return [(e["object"], e["seed"]) for e in episodes]

    assert tasks(sidecar["episodes"]) == tasks(usual)
    for episode, theirs in zip(sidecar["episodes"], usual, strict=True):
        assert episode["n_actions"] == theirs["n_actions"]
        mine = int(hue.meta.episodes[episode["episode_index"]]["dataset_from_index"])
        other = int(plain.meta.episodes[theirs["episode_index"]]["dataset_from_index"])
        for k in range(episode["n_actions"]):
            a, b = hue[mine + k], plain[other + k]
            assert torch.equal(a["action"], b["action"])
            assert torch.equal(a["observation.environment_state"], b["observation.environment_state"])
            assert not torch.equal(a["observation.images.top"], b["observation.images.top"])
            assert hues(a["observation.images.top"]) >= 5 and hues(b["observation.images.top"]) <= 2
    from lerobot_graph_transporter.hub import dataset_card_kwargs

    assert "--bead-colors hue" in json.dumps(dataset_card_kwargs(root))
    assert "--bead-colors" not in json.dumps(dataset_card_kwargs(tiny_dataset))
    with pytest.raises(ValueError, match="render their beads differently"):
        merge([tiny_dataset, root], tmp_path / "mixed", "test/mixed")
