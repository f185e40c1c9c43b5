"""LeRobot's own tools on a tiny generated dataset: lerobot-train -> checkpoint -> lerobot-eval,
then the imitation metric, the model card and loading by repo id from the Hub cache, offline."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import BIN, SMALL, TINY_REPO_ID, run_tool
from gym_deformable import camera

from lerobot_graph_transporter.evaluation import lerobot_runs


def test_lerobot_train_writes_a_complete_checkpoint(trained):
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    names = {p.name for p in ckpt.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json"} <= names
    assert any(n.startswith("policy_preprocessor") for n in names)
    assert any(n.startswith("policy_postprocessor") for n in names)
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "graph_transporter" and config["fcn_width"] == 8
    assert lerobot_runs.trained_steps(trained) == 3
    curve = lerobot_runs.learning_curve(trained.parent / "train.log")
    assert [p["step"] for p in curve] == [1, 2, 3]
    assert all("pick_loss" in p and "keypoint_loss" in p for p in curve)


def _one_step_on(dataset: Path, out: Path) -> list[str]:
    """lerobot-train flags for one quiet step on the tiny dataset, checkpointed, into ``out``."""
    return [
        f"--dataset.repo_id={TINY_REPO_ID}",
        f"--dataset.root={dataset}",
        f"--output_dir={out}",
        "--steps=1",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=1",
        "--wandb.enable=false",
    ]


def test_plain_flags_work_without_a_config_file(tiny_dataset, tmp_path):
    """The documented command: --policy.type=graph_transporter and no plugin flag."""
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=graph_transporter",
        "--policy.use_graph=false",
        *SMALL,
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        *_one_step_on(tiny_dataset, tmp_path / "flags"),
    ]
    run_tool(cmd)
    config = json.loads((tmp_path / "flags/checkpoints/last/pretrained_model/config.json").read_text())
    assert config["use_graph"] is False


@pytest.mark.parametrize(
    "flags, reason",
    [
        (["--policy.num_keypoints=0"], "GraphTransporterConfig: num_keypoints must be a positive integer"),
        (["--env.type=deformable", "--env.task=Rope-v9"], "DeformableEnvConfig: --env.task must be one of"),
        (
            ["--env.type=deformable", "--env.task=RopeRing-v0", "--env.goal_shapes=[N]"],
            "DeformableEnvConfig: goal shapes must be a non-empty subset of the rope ring's",
        ),
    ],
)
def test_lerobot_train_says_which_value_is_invalid(tmp_path, flags, reason):
    """draccus reports only "Couldn't instantiate class ..."; the configs say why."""
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=graph_transporter",
        *flags,
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/never_read",
        f"--dataset.root={tmp_path / 'never_read'}",
        f"--output_dir={tmp_path / 'out'}",
    ]
    run = run_tool(cmd, succeed=False)
    assert run.returncode != 0
    assert reason in run.stderr, run.stderr[-3000:]
    assert not (tmp_path / "out").exists()


def test_lerobot_eval_says_which_env_value_is_invalid_without_the_parsers_traceback(tmp_path):
    """lerobot-eval's --env is not optional, so draccus's error is uncaught: one line, not 50."""
    cmd = [
        str(BIN / "lerobot-eval"),
        "--env.type=deformable",
        "--env.task=Rope-v9",
        f"--policy.path={tmp_path / 'never_read'}",
        f"--output_dir={tmp_path / 'out'}",
    ]
    run = run_tool(cmd, succeed=False)
    assert run.returncode == 1
    assert "DeformableEnvConfig: --env.task must be one of" in run.stderr, run.stderr[-3000:]
    assert "Couldn't instantiate class DeformableEnvConfig" in run.stderr
    assert "draccus/parsers/decoding.py" not in run.stderr, run.stderr[-3000:]
    assert not (tmp_path / "out").exists()


def test_env_goal_shapes_flag_reaches_the_envs_lerobot_eval_makes():
    """--env.goal_shapes as lerobot-eval's parser reads it; left out, the gym kwargs are as before."""
    import draccus

    from lerobot_graph_transporter.env_config import DeformableEnvConfig

    assert "goal_shapes" not in DeformableEnvConfig().gym_kwargs
    config = draccus.parse(DeformableEnvConfig, args=["--task=Rope-v0", "--goal_shapes=[V, N]"])
    assert config.gym_kwargs["goal_shapes"] == ["V", "N"]
    vec = config.create_envs(2)["deformable"][0]
    vec.reset(seed=[1, 2])
    assert [e.unwrapped.task_plan.shape in ("V", "N") for e in vec.envs] == [True, True]
    vec.close()


def _lerobot_eval(
    ckpt: Path, out: Path, *, n_episodes: int, batch_size: int, seed: int, extra: tuple[str, ...] = ()
) -> dict:
    """lerobot-eval of the checkpoint on the ring (``extra``: more flags); its ``summarize_eval``."""
    cmd = [
        str(BIN / "lerobot-eval"),
        f"--policy.path={ckpt}",
        "--env.type=deformable",
        "--env.task=RopeRing-v0",
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={batch_size}",
        "--policy.device=cpu",
        f"--output_dir={out}",
        f"--seed={seed}",
        *extra,
    ]
    run_tool(cmd)
    return lerobot_runs.summarize_eval(json.loads((out / "eval_info.json").read_text()))


def _video_frames(path: str) -> np.ndarray:
    import av

    with av.open(path) as video:
        return np.stack([frame.to_ndarray(format="rgb24") for frame in video.decode(video=0)])


def test_lerobot_eval_runs_the_checkpoint_and_its_episodes_do_not_depend_on_the_batch(trained, tmp_path):
    """``compare`` pairs runs made at other ``--eval.batch_size``: lerobot-eval seeds episode k with
    seed + k whatever the batch, so the second episode of a batch of 2 from seed 7 is the episode
    a batch of 1 from seed 8 runs, frame for frame."""
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    summary = _lerobot_eval(ckpt, tmp_path / "eval", n_episodes=2, batch_size=2, seed=7)
    assert summary["n_tasks"] == 2
    # an untrained policy rarely solves a task; each episode used between 1 and 20 actions
    assert all(1 <= a <= 20 for a in summary["episode_actions"])
    assert len(summary["video_paths"]) == 2, "lerobot-eval should write episode videos"
    alone = _lerobot_eval(ckpt, tmp_path / "alone", n_episodes=1, batch_size=1, seed=8)
    assert alone["episode_actions"] == summary["episode_actions"][1:]
    in_batch, by_itself = _video_frames(summary["video_paths"][1]), _video_frames(alone["video_paths"][0])
    assert in_batch.shape == by_itself.shape and np.array_equal(in_batch, by_itself)
    assert not np.array_equal(_video_frames(summary["video_paths"][0])[0], by_itself[0])  # another task


def test_lerobot_eval_records_its_rollouts_as_datasets(trained, tmp_path):
    """``--eval.recording=true``: one LeRobotDataset per parallel env, a frame per action, each
    episode starting from its task's state. LeRobot 0.6.1 makes each batch's datasets in the same
    folder, so a run records only when its episodes fit one batch (README)."""
    import gymnasium as gym
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "eval"
    summary = _lerobot_eval(ckpt, out, n_episodes=2, batch_size=2, seed=7, extra=("--eval.recording=true",))
    for i, actions in enumerate(summary["episode_actions"]):
        root = out / "recordings" / "deformable_0" / f"env_{i}"
        recorded = LeRobotDataset(f"eval_recording_env_{i}", root=root, video_backend="pyav")
        assert recorded.num_episodes == 1 and recorded.num_frames == actions
        first = recorded[0]
        assert first["observation.images.top"].shape == (3, camera.IMAGE_SIZE, camera.IMAGE_SIZE)
        env = gym.make("gym_deformable/RopeRing-v0")
        state = env.reset(seed=7 + i)[0]["environment_state"]
        env.close()
        assert np.array_equal(first["environment_state"].numpy(), state.astype(np.float32))


def test_imitation_metric_on_the_test_split(trained, tiny_dataset):
    from lerobot_graph_transporter.evaluation.imitation import evaluate_imitation

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    from lerobot_graph_transporter.demonstrations.generate import load_sidecar
    from lerobot_graph_transporter.evaluation.imitation import errors_of_shapes

    errors = evaluate_imitation(ckpt, tiny_dataset, TINY_REPO_ID, "test", progress=False)
    assert set(errors) == {"rope", "ring"}
    test = [e for e in load_sidecar(tiny_dataset)["episodes"] if e["split"] == "test"]
    for obj, e in errors.items():
        assert 0 <= e["e_pick"] <= 1 and 0 <= e["e_place"] <= 1 and e["n_frames"] > 0
        # per goal shape: the shapes of the object's test episodes, their frames adding up, and
        # every shape together giving back the whole split's errors
        mine = [t for t in test if t["object"] == obj]
        frames = {t["goal_shape"]: 0 for t in mine}
        for t in mine:
            frames[t["goal_shape"]] += t["n_actions"]
        assert {s: p["n_frames"] for s, p in e["by_shape"].items()} == frames
        whole = errors_of_shapes(e, tuple(e["by_shape"]))
        assert whole["n_frames"] == e["n_frames"]
        assert whole["e_pick"] == pytest.approx(e["e_pick"])
        assert whole["e_place"] == pytest.approx(e["e_place"])


def test_imitation_command_prints_each_goal_shape(trained, tiny_dataset, tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "not yet made" / "errors.json"  # --output makes its folder
    assert (
        cli_main(
            [
                "imitation",
                f"--policy.path={ckpt}",
                f"--dataset.root={tiny_dataset}",
                f"--dataset.repo_id={TINY_REPO_ID}",
                f"--output={out}",
            ]
        )
        == 0
    )
    printed, errors = capsys.readouterr().out, json.loads(out.read_text())
    for obj, e in errors.items():
        assert f"| {obj} | all | {e['e_pick']:.3f} | {e['e_place']:.3f} | {e['n_frames']} |" in printed
        for shape, part in e["by_shape"].items():
            assert f"| {obj} | {shape} | {part['e_pick']:.3f} |" in printed


def test_imitation_warns_when_the_split_holds_tasks_the_checkpoint_trained_on(
    trained, tiny_dataset, tmp_path, capsys
):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.demonstrations.generate import episodes_of
    from lerobot_graph_transporter.evaluation.imitation import seen_in_training

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    assert seen_in_training(ckpt, tiny_dataset, "test") == []  # trained on the train split alone
    assert seen_in_training(ckpt, tiny_dataset, "train") == episodes_of(tiny_dataset, "train")
    # the same checkpoint as lerobot-train records it without --dataset.episodes: every split seen
    everything = tmp_path / "pretrained_model"
    shutil.copytree(ckpt, everything)
    config = json.loads((everything / "train_config.json").read_text())
    config["dataset"]["episodes"] = None
    (everything / "train_config.json").write_text(json.dumps(config))
    test = episodes_of(tiny_dataset, "test")
    assert seen_in_training(everything, tiny_dataset, "test") == test
    for path, warned in ((ckpt, False), (everything, True)):
        argv = ["imitation", f"--policy.path={path}", f"--dataset.root={tiny_dataset}"]
        assert (
            cli_main(
                [*argv, f"--dataset.repo_id={TINY_REPO_ID}", f"--output={tmp_path / f'e_{warned}.json'}"]
            )
            == 0
        )
        err = capsys.readouterr().err
        assert (f"warning: {len(test)} of the {len(test)} test episodes" in err) is warned, err
        assert ("not a held-out one" in err) is warned


def test_resume_continues_a_run(trained, tiny_dataset):
    """lerobot_runs.train resumes from the last checkpoint instead of starting over."""
    copy = trained.parent / "resumed"
    shutil.copytree(trained, copy, symlinks=True)
    cfg_path = copy / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["output_dir"] = str(copy)
    cfg["steps"] = 4
    cfg_path.write_text(json.dumps(cfg))
    lerobot_runs.train(
        copy,
        tiny_dataset,
        TINY_REPO_ID,
        [0, 1],
        steps=4,
        batch_size=2,
        seed=1,
        policy_args=SMALL,
        echo=False,
        num_workers=0,
    )
    assert lerobot_runs.trained_steps(copy) == 4
    command = (copy.parent / "resumed.log").read_text().splitlines()[0]
    assert "--resume=true" in command and "--policy.device=cpu" in command  # this run's device


def test_fine_tuning_starts_from_the_checkpoint_and_keeps_the_detectors_own_rate(
    trained, tiny_dataset, tmp_path
):
    """``lerobot-train --policy.path=<checkpoint>`` (DAgger's fine-tune, docs/usage.md): the
    checkpoint's weights and settings with the flags given on top. One step at a policy rate of
    1e-7 moves the policy's weights by about that, where a fresh start would differ everywhere,
    and the jointly trained detector still moves at its own ``detector_lr``."""
    from safetensors.torch import load_file

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "fine_tuned"
    cmd = [
        str(BIN / "lerobot-train"),
        f"--policy.path={ckpt}",
        "--policy.optimizer_lr=1e-7",
        "--policy.device=cpu",
        *_one_step_on(tiny_dataset, out),
        "--dataset.episodes=[0, 1]",
        "--seed=1",
    ]
    run_tool(cmd)
    tuned_dir = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((tuned_dir / "config.json").read_text())
    assert config["optimizer_lr"] == 1e-7 and config["fcn_width"] == 8  # the flag, the checkpoint's
    before = load_file(str(ckpt / "model.safetensors"))
    after = load_file(str(tuned_dir / "model.safetensors"))
    assert before.keys() == after.keys()
    weights = [k for k in before if before[k].is_floating_point() and "running_" not in k]

    def moved(prefix: str) -> float:
        return max((after[k] - before[k]).abs().max().item() for k in weights if k.startswith(prefix))

    assert moved("net.") <= 1e-6  # Adam's first step moves a weight by at most its rate
    detector_lr = config["detector_lr"]
    assert 0.5 * detector_lr <= moved("detector.") <= 1.5 * detector_lr


def _tiny_run(tiny_dataset, **overrides) -> dict:
    """``lerobot_runs.train`` arguments for 4 quiet steps on the tiny data's first two episodes."""
    args = dict(
        dataset_root=tiny_dataset,
        repo_id=TINY_REPO_ID,
        episodes=[0, 1],
        steps=4,
        batch_size=2,
        echo=False,
        num_workers=0,
    )
    return {**args, **overrides}


def test_same_seed_gives_the_same_weights_and_resuming_loses_nothing(tiny_dataset, tmp_path):
    """Seeded runs are reproducible bit for bit on one thread count, and a run interrupted after
    its step-2 checkpoint and resumed ends with the weights of one that never stopped: the
    sampler's position, the optimiser, the schedule and the random state of the SE(2)
    augmentation (the model's only randomness) are all restored."""
    from safetensors.torch import load_file

    common = _tiny_run(
        tiny_dataset,
        seed=7,
        policy_args=[*SMALL, "--policy.se2_augmentation=true"],
        threads=1,
        log_freq=1,
        save_freq=2,
    )
    for run in ("first", "second"):
        lerobot_runs.train(tmp_path / run, **common)
    # An interruption between the two checkpoints: the step-4 one never got written.
    shutil.rmtree(tmp_path / "second" / "checkpoints" / "000004")
    (tmp_path / "second" / "checkpoints" / "last").unlink()
    (tmp_path / "second" / "checkpoints" / "last").symlink_to("000002")
    assert lerobot_runs.trained_steps(tmp_path / "second") == 2
    lerobot_runs.train(tmp_path / "second", **common)

    def weights(run: str, step: int) -> dict:
        ckpt = tmp_path / run / "checkpoints" / f"{step:06d}" / "pretrained_model"
        return load_file(ckpt / "model.safetensors")

    for step in (2, 4):
        a, b = weights("first", step), weights("second", step)
        assert a.keys() == b.keys()
        assert all(a[k].equal(b[k]) for k in a), f"step {step} weights differ"
    before, after = weights("first", 2), weights("first", 4)
    assert any(not before[k].equal(after[k]) for k in before)  # the steps did train


def test_detector_export_and_reload(trained, tmp_path):
    """A trained detector can be saved and loaded by path into a new policy."""
    import torch

    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "detector.safetensors"
    assert cli_main(["export-detector", "--policy.path", str(ckpt), "--output", str(out)]) == 0
    source = GraphTransporterPolicy.from_pretrained(ckpt)
    config = source.config
    config.detector_path = str(out)
    config.train_detector = False
    fresh = GraphTransporterPolicy(config)
    fresh_state = fresh.detector.state_dict()
    for name, value in source.detector.state_dict().items():
        assert torch.equal(value, fresh_state[name]), name
    assert not any(p.requires_grad for p in fresh.detector.parameters())
    config.detector_path = str(tmp_path / "missing.safetensors")
    with pytest.raises(FileNotFoundError, match="detector_path"):
        GraphTransporterPolicy(config)


def _evaluate_args(ckpt: Path, dataset: Path, out: Path, *extra: str) -> list[str]:
    """``graph-transporter evaluate`` on the tiny dataset, one task per object, one env at a time."""
    return [
        "evaluate",
        f"--policy.path={ckpt}",
        f"--dataset.root={dataset}",
        f"--dataset.repo_id={TINY_REPO_ID}",
        f"--output-dir={out}",
        "--eval-episodes=1",
        "--eval-batch-size=1",
        *extra,
    ]


def test_evaluate_command_measures_both_objects_and_resumes(trained, tiny_dataset, tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.demonstrations.generate import dataset_digest

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    args = _evaluate_args(ckpt, tiny_dataset, tmp_path / "evaluate")
    assert cli_main(args) == 0
    summary = json.loads((tmp_path / "evaluate" / "summary.json").read_text())
    for obj in ("rope", "ring"):
        assert summary[obj]["n_tasks"] == 1 and 0 <= summary[obj]["e_pick"] <= 1
        assert 1 <= summary[obj]["episode_actions"][0] <= 20
    assert "| rope |" in capsys.readouterr().out
    # a second run reuses what was measured: a planted imitation value comes back unchanged
    cache = tmp_path / "evaluate" / "imitation_test.json"
    record = json.loads((tmp_path / "evaluate" / "imitation_test.dataset.json").read_text())
    assert record["digest"] == dataset_digest(tiny_dataset) and record["repo_id"] == TINY_REPO_ID
    planted = json.loads(cache.read_text())
    planted["rope"]["e_pick"] = 0.5
    cache.write_text(json.dumps(planted))
    assert cli_main(args) == 0
    assert json.loads((tmp_path / "evaluate" / "summary.json").read_text())["rope"]["e_pick"] == 0.5
    # asking for more episodes than were run is refused instead of silently reusing them
    assert cli_main([*args[:-2], "--eval-episodes=2", "--eval-batch-size=1"]) == 2
    assert "holds 1 episodes, not 2" in capsys.readouterr().err

    # compare: the summary against its own lerobot-eval folder agrees task by task
    assert summary["seed"] == 100_000 and summary["eval_batch_size"] == 1
    capsys.readouterr()
    evaluated = tmp_path / "evaluate"
    assert cli_main(["compare", f"a={evaluated / 'summary.json'}", f"b={evaluated / 'eval'}"]) == 0
    captured = capsys.readouterr()
    table = captured.out
    for obj in ("rope", "ring"):
        n = summary[obj]["successes"]
        assert f"| {obj} | b | {n} / 1 | 0 | 0 | 1.000 |" in table
    # each object's episodes carry the digest of the simulation that ran them, beside them too;
    # a run from another simulation build is compared with a warning
    from gym_deformable.fingerprint import simulation_fingerprint

    for obj in ("rope", "ring"):
        assert summary[obj]["simulation_fingerprint"] == simulation_fingerprint()
        beside = evaluated / "eval" / obj / "simulation_fingerprint.txt"
        assert beside.read_text().strip() == simulation_fingerprint()
    assert "another simulation build" not in captured.err
    rebuilt = json.loads(json.dumps(summary))
    rebuilt["ring"]["simulation_fingerprint"] = "0" * 16
    (tmp_path / "rebuilt.json").write_text(json.dumps(rebuilt))
    assert cli_main(["compare", f"a={evaluated / 'eval'}", f"b={tmp_path / 'rebuilt.json'}"]) == 0
    err = capsys.readouterr().err
    assert "warning: b on ring ran on another simulation build than a" in err and "b on rope" not in err
    # a run on other tasks, or one that is not an evaluation, is refused
    other = dict(summary, seed=7)
    (tmp_path / "other.json").write_text(json.dumps(other))
    assert cli_main(["compare", f"a={evaluated / 'summary.json'}", f"b={tmp_path / 'other.json'}"]) == 2
    assert "different tasks" in capsys.readouterr().err
    assert cli_main(["compare", f"a={evaluated / 'summary.json'}", f"b={tmp_path}"]) == 2
    assert "not a lerobot-eval folder" in capsys.readouterr().err


def test_evaluate_objects_measures_only_those_and_compare_pairs_the_common_ones(
    tmp_path, monkeypatch, capsys
):
    from lerobot_graph_transporter.cli import main as cli_main

    commands = _faked_eval_commands(monkeypatch)  # the real lerobot-eval of one object: tests above
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    out = tmp_path / "evaluate"
    out.mkdir()
    # as on a dataset made with `generate --objects rope`: the imitation errors know no ring
    rope_errors = {"rope": {"e_pick": 0.1, "e_place": 0.2, "n_frames": 3}}
    (out / "imitation_test.json").write_text(json.dumps(rope_errors))
    assert cli_main(_two_tasks_args(ckpt, out, "--dataset.root=data", "--objects", "ring")) == 0
    assert [c for c in commands if "--env.task=RopeRing-v0" not in c] == [] and len(commands) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["objects"] == ["ring"] and "rope" not in summary
    assert summary["ring"]["n_tasks"] == 2 and "e_pick" not in summary["ring"]
    assert not (out / "eval" / "rope").exists()
    assert "| ring | n/a | n/a |" in capsys.readouterr().out
    # compare pairs the objects every run measured, and says which it left out
    both = dict(summary, rope={"episode_successes": [True]})
    del both["objects"]
    (tmp_path / "both.json").write_text(json.dumps(both))
    assert cli_main(["compare", f"a={tmp_path / 'both.json'}", f"b={out / 'eval'}"]) == 0
    captured = capsys.readouterr()
    assert "| ring | b |" in captured.out and "| rope |" not in captured.out
    assert "rope left out" in captured.err
    rope_only = {"rope": {"episode_successes": [True]}}  # an older file of one object, no "objects"
    (tmp_path / "rope2.json").write_text(json.dumps(rope_only))
    assert cli_main(["compare", f"a={tmp_path / 'rope2.json'}", f"b={tmp_path / 'both.json'}"]) == 0
    assert "| rope | b | 1 / 1 |" in capsys.readouterr().out
    (tmp_path / "rope.json").write_text(json.dumps(rope_only))
    assert cli_main(["compare", f"a={tmp_path / 'rope.json'}", f"b={out / 'summary.json'}"]) == 2
    assert "no object in common" in capsys.readouterr().err
    # the other object measured later in the same folder: the summary holds both, the ring's unchanged
    assert cli_main(_two_tasks_args(ckpt, out, "--dataset.root=data", "--objects", "rope")) == 0
    assert len(commands) == 2 and "--env.task=Rope-v0" in commands[1]
    assert "ring: kept from an earlier run" in capsys.readouterr().out
    merged = json.loads((out / "summary.json").read_text())
    assert merged["objects"] == ["rope", "ring"] and merged["ring"] == summary["ring"]
    assert merged["rope"]["n_tasks"] == 2 and merged["rope"]["e_pick"] == 0.1


def test_evaluate_with_other_inference_masks_keeps_its_own_measurements(trained, tiny_dataset, tmp_path):
    from lerobot_graph_transporter.cli import main as cli_main

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "evaluate"
    # One object per setting: each setting's path to lerobot-eval is the same for both (the
    # per-object runs are test_evaluate_command_measures_both_objects_and_resumes's).
    args = _evaluate_args(ckpt, tiny_dataset, out)
    assert cli_main([*args, "--policy.inference_masks=pick_only", "--objects", "rope"]) == 0
    summary = json.loads((out / "summary_masks_pick_only.json").read_text())
    assert summary["inference_masks"] == "pick_only" and summary["rope"]["n_tasks"] == 1
    assert (out / "imitation_test_masks_pick_only.json").exists()
    assert not (out / "summary.json").exists() and not (out / "eval").exists()  # no mix with as-trained
    # lerobot-eval itself ran the policy with the override on top of the checkpoint's config
    assert "'inference_masks': 'pick_only'" in (out / "eval_masks_pick_only" / "rope.log").read_text()
    # test-time augmentation is another measurement again, and reaches lerobot-eval the same way
    assert cli_main([*args, "--policy.test_time_augmentation=dihedral", "--objects", "rope"]) == 0
    summary = json.loads((out / "summary_tta_dihedral.json").read_text())
    assert summary["test_time_augmentation"] == "dihedral" and summary["inference_masks"] is None
    assert (out / "imitation_test_tta_dihedral.json").exists()
    log = (out / "eval_tta_dihedral" / "rope.log").read_text()
    assert "'test_time_augmentation': 'dihedral'" in log and "'inference_masks': 'as_trained'" in log
    # so are the chain place and the chain pick prior (chains linked along the object), together:
    # each reaches lerobot-eval as one more override
    chain = ["--policy.place_source=chain", "--policy.pick_prior=chain", "--policy.chain_links=on_object"]
    assert cli_main([*args, *chain, "--objects", "ring", "--no-imitation"]) == 0
    summary = json.loads((out / "summary_place_chain_pick_prior_chain_links_on_object.json").read_text())
    assert (summary["place_source"], summary["pick_prior"], summary["chain_links"]) == (
        "chain",
        "chain",
        "on_object",
    )
    assert summary["ring"]["n_tasks"] == 1 and summary["test_time_augmentation"] is None
    log = (out / "eval_place_chain_pick_prior_chain_links_on_object" / "ring.log").read_text()
    assert (
        "'place_source': 'chain'" in log
        and "'pick_prior': 'chain'" in log
        and "'chain_links': 'on_object'" in log
    )


def _fake_imitation_means(monkeypatch, checkpoint_module, fake) -> None:
    """``imitation_errors`` measuring ``fake``'s means (its arguments: ``frame_errors``'), kept as
    they are: the tests using it are about caching and threads, not the per-frame errors."""
    monkeypatch.setattr(checkpoint_module, "frame_errors", fake)
    monkeypatch.setattr(checkpoint_module, "imitation_means", lambda means: means)


def _checkpoint_files(folder: Path) -> Path:
    """The two files evaluate checks for before it starts (the measurements are faked)."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"type": "graph_transporter"}))
    (folder / "model.safetensors").write_bytes(b"")
    return folder


def _fake_eval_info(cmd: list[str]) -> Path:
    """What a lerobot-eval run of two episodes, one of them solved, leaves in its --output_dir."""
    out = Path(next(a for a in cmd if a.startswith("--output_dir=")).split("=", 1)[1])
    out.mkdir(parents=True)
    metrics = {"successes": [True, False], "sum_rewards": [-3.0, -20.0]}
    (out / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": metrics}]}))
    return out


def _two_tasks_args(ckpt: Path, out: Path, *extra: str) -> list[str]:
    """``graph-transporter evaluate`` of ``ckpt`` on two held-out tasks per object, for the tests
    whose measurements are faked (``_fake_eval_info``'s two episodes)."""
    return ["evaluate", f"--policy.path={ckpt}", f"--output-dir={out}", "--eval-episodes=2", *extra]


def _faked_eval_commands(monkeypatch) -> list[list[str]]:
    """Every lerobot-eval command evaluate runs from now on, each answered by ``_fake_eval_info``."""
    commands: list[list[str]] = []

    def fake_run_logged(cmd, log_path, echo, threads=None, label="", progress=None):
        commands.append(cmd)
        _fake_eval_info(cmd)

    monkeypatch.setattr(lerobot_runs, "_run_logged", fake_run_logged)
    return commands


def test_evaluate_caps_the_threads_of_both_measurements(tmp_path, monkeypatch, capsys):
    """--threads reaches the in-process imitation error (torch's pool, restored after) and each
    lerobot-eval run; a bad value is refused before anything runs; --jobs shares the cores."""
    import torch

    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import checkpoint as checkpoint_module

    seen = {}

    def fake_imitation(*args, **kwargs):
        seen["imitation"] = torch.get_num_threads()
        return {obj: {"e_pick": 0.1, "e_place": 0.2, "n_frames": 3} for obj in ("rope", "ring")}

    def fake_run_logged(cmd, log_path, echo, threads=None, label="", progress=None):
        seen.setdefault("lerobot-eval", []).append(threads)
        _fake_eval_info(cmd)

    _fake_imitation_means(monkeypatch, checkpoint_module, fake_imitation)
    monkeypatch.setattr(lerobot_runs, "_run_logged", fake_run_logged)
    before = torch.get_num_threads()
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    args = ["evaluate", f"--policy.path={ckpt}", "--dataset.root=data", f"--output-dir={tmp_path}"]
    assert cli_main([*args, "--eval-episodes=2", "--threads=1"]) == 0
    assert seen == {"imitation": 1, "lerobot-eval": [1, 1]}
    assert torch.get_num_threads() == before
    assert json.loads((tmp_path / "summary.json").read_text())["threads"] == 1
    for bad in ("--threads=0", "--eval-episodes=0"):  # refused as parsed, before any measurement
        with pytest.raises(SystemExit):
            cli_main([*args, bad])
        assert f"argument {bad.split('=')[0]}: must be >= 1, got 0" in capsys.readouterr().err
    assert seen == {"imitation": 1, "lerobot-eval": [1, 1]}
    # Without --threads the two objects run side by side sharing the cores (--jobs 2, the
    # default) or in turn uncapped (--jobs 1); an object already measured takes no share.
    for jobs, expected in ((2, [max(1, (os.cpu_count() or 1) // 2)] * 2), (1, [None, None])):
        seen.clear()
        out = tmp_path / f"jobs_{jobs}"
        assert cli_main([*args[:-1], f"--output-dir={out}", "--eval-episodes=2", f"--jobs={jobs}"]) == 0
        assert seen["lerobot-eval"] == expected
        assert json.loads((out / "summary.json").read_text())["jobs"] == jobs
    shutil.rmtree(tmp_path / "jobs_2" / "eval" / "ring")
    seen.clear()
    assert cli_main([*args[:-1], f"--output-dir={tmp_path / 'jobs_2'}", "--eval-episodes=2"]) == 0
    assert seen["lerobot-eval"] == [None]


def test_evaluate_without_imitation_measures_success_alone(tmp_path, monkeypatch, capsys):
    """--no-imitation never computes the imitation error: the summary has success, no e_pick."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import checkpoint as checkpoint_module

    calls = []

    def fake_imitation(*args, **kwargs):
        calls.append(kwargs)
        return {obj: {"e_pick": 0.1, "e_place": 0.2, "n_frames": 3} for obj in ("rope", "ring")}

    def fake_run_logged(cmd, log_path, echo, threads=None, label="", progress=None):
        out = _fake_eval_info(cmd)
        evaluated.append(out.name)
        assert label == out.name  # the echoed lines say which object, not the long folder pair

    evaluated = []
    _fake_imitation_means(monkeypatch, checkpoint_module, fake_imitation)
    monkeypatch.setattr(lerobot_runs, "_run_logged", fake_run_logged)
    args = ["evaluate", f"--policy.path={tmp_path / 'ckpt'}", f"--output-dir={tmp_path}", "--eval-episodes=2"]
    assert cli_main([*args, "--no-imitation"]) == 2  # no checkpoint: refused before lerobot-eval
    assert "no checkpoint at" in capsys.readouterr().err and evaluated == []
    _checkpoint_files(tmp_path / "ckpt")
    assert cli_main(args) == 2  # the imitation error needs a dataset
    assert "--dataset.root is required" in capsys.readouterr().err
    assert cli_main([*args, "--no-imitation"]) == 0
    assert calls == []
    summary = json.loads((tmp_path / "summary.json").read_text())
    for obj in ("rope", "ring"):
        assert summary[obj]["successes"] == 1 and "e_pick" not in summary[obj]
    assert "| rope | n/a | n/a | 50 % |" in capsys.readouterr().out
    # the same folder without the flag adds the errors and reuses the episodes
    assert cli_main([*args, "--dataset.root=data"]) == 0
    assert len(calls) == 1 and sorted(evaluated) == ["ring", "rope"]
    assert json.loads((tmp_path / "summary.json").read_text())["ring"]["e_place"] == 0.2
    # and a later --no-imitation run keeps the errors measured, without measuring them again
    capsys.readouterr()
    assert cli_main([*args, "--no-imitation"]) == 0
    assert len(calls) == 1
    assert json.loads((tmp_path / "summary.json").read_text())["ring"]["e_place"] == 0.2
    assert "| rope | 0.100 | 0.200 | 50 % |" in capsys.readouterr().out


def test_evaluate_goal_shapes_draws_other_tasks_into_their_own_folders(tmp_path, monkeypatch, capsys):
    """--goal-shapes reaches lerobot-eval as --env.goal_shapes, keeps its episodes apart from the
    usual tasks' (folders, summary, a record beside them) and compare refuses to pair the two."""
    from lerobot_graph_transporter.cli import main as cli_main

    commands = _faked_eval_commands(monkeypatch)
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    args = _two_tasks_args(ckpt, tmp_path, "--no-imitation")
    assert cli_main([*args, "--objects", "rope"]) == 0
    assert not any(a.startswith("--env.goal_shapes") for a in commands[-1])
    assert cli_main([*args, "--objects", "rope", "--goal-shapes", "V", "N"]) == 0
    assert "--env.goal_shapes=[V,N]" in commands[-1]  # the rope's own order, however spelled
    summary = json.loads((tmp_path / "summary_goal_shapes_V_N.json").read_text())
    assert summary["goal_shapes"] == {"rope": ["V", "N"]} and summary["rope"]["goal_shapes"] == ["V", "N"]
    assert set(summary["rope"]["success_by_shape"]) <= {"V", "N"}  # drawn as the shaped env drew them
    beside = tmp_path / "eval_goal_shapes_V_N" / "rope" / "goal_shapes.json"
    assert json.loads(beside.read_text()) == ["V", "N"]
    assert json.loads((tmp_path / "summary.json").read_text())["rope"]["goal_shapes"] is None
    capsys.readouterr()
    for other in (tmp_path / "summary_goal_shapes_V_N.json", tmp_path / "eval_goal_shapes_V_N"):
        assert cli_main(["compare", f"a={tmp_path / 'summary.json'}", f"b={other}"]) == 2
        assert "different rope tasks (goal shapes ['V', 'N'] vs all" in capsys.readouterr().err
    # a folder of other shapes is never reused as these
    beside.write_text('["N"]')
    assert cli_main([*args, "--objects", "rope", "--goal-shapes", "N", "V"]) == 2
    assert "holds tasks of goal shapes ['N'], not ['V', 'N']" in capsys.readouterr().err
    # a shape the object does not have is refused before anything runs
    n_runs = len(commands)
    assert cli_main([*args, "--goal-shapes", "N"]) == 2
    assert "none of the ring's shapes" in capsys.readouterr().err and len(commands) == n_runs


def test_env_bead_colors_flag_renders_the_envs_lerobot_eval_makes_in_hues():
    """--env.bead_colors=hue as lerobot-eval's parser reads it reaches the env; left out, the gym
    kwargs are as before; a typo is refused with the reason."""
    import draccus

    from lerobot_graph_transporter.env_config import DeformableEnvConfig

    assert "bead_colors" not in DeformableEnvConfig().gym_kwargs
    config = draccus.parse(DeformableEnvConfig, args=["--task=Rope-v0", "--bead_colors=hue"])
    vec = config.create_envs(1)["deformable"][0]
    vec.reset(seed=[3])
    assert vec.envs[0].unwrapped.bead_colors == "hue"
    vec.close()
    with pytest.raises(ValueError, match="--env.bead_colors must be one of"):
        DeformableEnvConfig(bead_colors="rainbow")


def test_evaluate_bead_colors_follow_the_dataset_into_their_own_folders(tmp_path, monkeypatch, capsys):
    """evaluate renders the held-out tasks as --dataset.root's images (or --bead-colors says), keeps
    those episodes apart from the one-colour ones, never reuses a folder of the other kind, and
    refuses a rendering the dataset's images do not have."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.demonstrations.generate import SIDECAR

    commands = _faked_eval_commands(monkeypatch)
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    args = _two_tasks_args(ckpt, tmp_path, "--no-imitation", "--objects", "rope")
    assert cli_main(args) == 0
    assert not any(a.startswith("--env.bead_colors") for a in commands[-1])
    assert cli_main([*args, "--bead-colors", "hue"]) == 0
    assert "--env.bead_colors=hue" in commands[-1]
    summary = json.loads((tmp_path / "summary_hue_beads.json").read_text())
    assert summary["bead_colors"] == "hue" and summary["rope"]["bead_colors"] == "hue"
    beside = tmp_path / "eval_hue_beads" / "rope" / "bead_colors.txt"
    assert beside.read_text().strip() == "hue"
    assert json.loads((tmp_path / "summary.json").read_text())["rope"]["bead_colors"] == "uniform"
    # a hue dataset's model is evaluated on hue beads without the flag (its imitation cache is read)
    data = tmp_path / "hue_data"
    (data / SIDECAR).parent.mkdir(parents=True)
    (data / SIDECAR).write_text(json.dumps({"plan": {"bead_colors": "hue"}, "episodes": []}))
    hue_errors = {"rope": {"e_pick": 0.1, "e_place": 0.2}}
    (tmp_path / "imitation_test_hue_beads.json").write_text(json.dumps(hue_errors))
    # the one-colour test frames' errors are another measurement, never read as the hue ones
    (tmp_path / "imitation_test.json").write_text(json.dumps({"rope": {"e_pick": 0.7, "e_place": 0.7}}))
    n_runs = len(commands)
    with_data = [*args[:-3], f"--dataset.root={data}", "--objects", "rope"]
    assert cli_main(with_data) == 0
    assert len(commands) == n_runs  # the hue folder's episodes, reused
    assert json.loads((tmp_path / "summary_hue_beads.json").read_text())["rope"]["e_pick"] == 0.1
    capsys.readouterr()
    assert cli_main([*with_data, "--bead-colors", "uniform"]) == 2
    assert "images have bead_colors=hue" in capsys.readouterr().err and len(commands) == n_runs
    # a folder of the other rendering is never reused as this one
    beside.unlink()
    assert cli_main([*args, "--bead-colors", "hue"]) == 2
    assert "holds episodes with bead_colors=uniform, not hue" in capsys.readouterr().err
    # no dataset given: the checkpoint's training data say (lerobot-train's train_config.json)
    (ckpt / "train_config.json").write_text(json.dumps({"dataset": {"root": str(data)}}))
    elsewhere = [*args[:2], f"--output-dir={tmp_path / 'second'}", *args[3:]]
    assert cli_main(elsewhere) == 0
    assert "--env.bead_colors=hue" in commands[-1]
    assert "the checkpoint's training data" in capsys.readouterr().out
    (ckpt / "train_config.json").write_text(json.dumps({"dataset": {"root": str(tmp_path / "gone")}}))
    assert cli_main([*args[:2], f"--output-dir={tmp_path / 'third'}", *args[3:]]) == 0
    assert not any(a.startswith("--env.bead_colors") for a in commands[-1])


def _fake_dataset(folder: Path, seeds: list[int]) -> Path:
    """A dataset's sidecar alone (what ``generate.dataset_digest`` reads): one rope test episode per seed."""
    from lerobot_graph_transporter.demonstrations.generate import SIDECAR

    episodes = [
        {"episode_index": i, "object": "rope", "split": "test", "seed": seed} for i, seed in enumerate(seeds)
    ]
    (folder / SIDECAR).parent.mkdir(parents=True)
    (folder / SIDECAR).write_text(json.dumps({"plan": {}, "episodes": episodes}))
    return folder


def test_compare_names_the_run_whose_file_is_not_a_summary_and_refuses_a_label_twice(tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main

    good = tmp_path / "good.json"
    good.write_text(json.dumps({"rope": {"episode_successes": [True, False]}}))
    (tmp_path / "notes.txt").write_text("not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    for runs, message in (
        ([f"a={good}", f"b={tmp_path / 'notes.txt'}"], f"b: {tmp_path / 'notes.txt'} is not JSON"),
        ([f"a={good}", f"b={tmp_path / 'list.json'}"], "b: " + f"{tmp_path / 'list.json'} is not a summary"),
        ([f"a={good}", f"a={good}"], "label 'a' given twice"),
    ):
        assert cli_main(["compare", *runs]) == 2
        assert message in capsys.readouterr().err


def test_compare_pairs_the_imitation_errors_kept_beside_each_evaluation(tmp_path, monkeypatch, capsys):
    """evaluate keeps every frame's errors beside its imitation cache and names the cache in
    summary.json; compare then pairs each run's errors with the reference's on the same frames,
    and names (on stderr) a run it cannot pair: no frames kept, or another dataset."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import checkpoint
    from lerobot_graph_transporter.evaluation.metrics import paired_error_difference

    _faked_eval_commands(monkeypatch)
    episodes = [0, 0, 1, 1, 1]
    picks = {"ref": [0.02, 0.04, 0.03, 0.03, 0.05], "mine": [0.01, 0.03, 0.03, 0.02, 0.04]}

    def fake_frames(ckpt, root, repo_id, split, **kwargs):
        pick = picks[Path(ckpt).name]
        return {"rope": {"pick": pick, "place": [0.05] * 5, "episode": episodes, "shape": ["V"] * 5}}

    monkeypatch.setattr(checkpoint, "frame_errors", fake_frames)
    data = _fake_dataset(tmp_path / "data", [11, 12])
    for name in picks:
        ckpt = _checkpoint_files(tmp_path / name)
        out = tmp_path / "eval" / name
        assert cli_main(_two_tasks_args(ckpt, out, f"--dataset.root={data}", "--objects", "rope")) == 0
    mine = tmp_path / "eval" / "mine"
    summary = json.loads((mine / "summary.json").read_text())
    assert summary["imitation_cache"] == "imitation_test.json"
    assert summary["rope"]["e_pick"] == pytest.approx(0.026)
    capsys.readouterr()
    runs = [f"ref={tmp_path / 'eval' / 'ref' / 'summary.json'}", f"mine={mine / 'summary.json'}"]
    assert cli_main(["compare", *runs]) == 0
    out = capsys.readouterr().out
    test = paired_error_difference(picks["mine"], picks["ref"], episodes)
    assert "Imitation error paired against ref" in out
    interval = f"{test['difference']:+.4f} ({test['ci95_low']:+.4f} to {test['ci95_high']:+.4f})"
    assert f"| rope | e_pick | mine 0.0260 | ref 0.0340 | {interval} | {test['p_value']:.3f} | 5 / 2 |" in out
    assert "| rope | e_place | mine 0.0500 | ref 0.0500 | +0.0000" in out
    # a run evaluated without its frames kept, and one on another dataset: named, not paired
    (mine / "imitation_test.frames.json").unlink()
    assert cli_main(["compare", *runs]) == 0
    captured = capsys.readouterr()
    assert "Imitation error paired" not in captured.out
    assert "mine: no imitation errors paired, mine has no per-frame errors kept" in captured.err
    # evaluated again: the errors already there are kept as they are (no second measurement)
    assert (
        cli_main(_two_tasks_args(tmp_path / "mine", mine, f"--dataset.root={data}", "--objects", "rope")) == 0
    )
    assert not (mine / "imitation_test.frames.json").exists()
    (mine / "imitation_test.frames.json").write_text(json.dumps(fake_frames(mine, data, "local/x", "test")))
    record = tmp_path / "eval" / "ref" / "imitation_test.dataset.json"
    record.write_text(json.dumps({**json.loads(record.read_text()), "digest": "another"}))
    assert cli_main(["compare", *runs]) == 0
    assert "mine: no imitation errors paired, measured on another dataset than ref" in capsys.readouterr().err
    # a reproduce folder's eval/<row> finds its frames in imitation/<row>.frames.json
    from lerobot_graph_transporter.evaluation.compare import load_run

    folder = tmp_path / "reproduce" / "eval" / "baseline"
    _fake_eval_info([f"--output_dir={folder / 'rope'}"])
    assert load_run("b", folder)["imitation_cache"] is None
    cache = tmp_path / "reproduce" / "imitation" / "baseline.json"
    cache.parent.mkdir()
    cache.write_text("{}")
    assert load_run("b", folder)["imitation_cache"] == str(cache)


def test_evaluate_never_reads_one_datasets_imitation_error_as_anothers(tmp_path, monkeypatch, capsys):
    """The imitation cache records the dataset it was measured on: a copy of it reads the cache,
    another dataset (other tasks) is refused with what to do; a cache from before the record is read."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.demonstrations.generate import dataset_digest
    from lerobot_graph_transporter.evaluation import checkpoint

    _faked_eval_commands(monkeypatch)
    measured: list[Path] = []

    def fake_measure(ckpt, root, repo_id, split, **kwargs):
        measured.append(Path(root))
        return {"rope": {"e_pick": 0.1 * len(measured), "e_place": 0.2}}

    _fake_imitation_means(monkeypatch, checkpoint, fake_measure)
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    first = _fake_dataset(tmp_path / "first", [11, 12])
    out = tmp_path / "out"

    def evaluate(data: Path) -> int:
        return cli_main(_two_tasks_args(ckpt, out, f"--dataset.root={data}", "--objects", "rope"))

    assert evaluate(first) == 0 and measured == [first]
    record = json.loads((out / "imitation_test.dataset.json").read_text())
    assert record["digest"] == dataset_digest(first) and record["root"] == str(first)
    # the same dataset elsewhere is the same measurement
    copy = _fake_dataset(tmp_path / "copy", [11, 12])
    assert evaluate(copy) == 0 and measured == [first]
    # other tasks: refused, the cache and the summary left as they were
    other = _fake_dataset(tmp_path / "other", [11, 13])
    capsys.readouterr()
    assert evaluate(other) == 2 and measured == [first]
    err = capsys.readouterr().err
    assert "measured on another dataset" in err and str(first) in err and "--output-dir" in err
    assert json.loads((out / "summary.json").read_text())["rope"]["e_pick"] == 0.1
    # a cache written before the record: taken as it is (nothing to tell it by)
    (out / "imitation_test.dataset.json").unlink()
    assert evaluate(other) == 0 and measured == [first]


def test_evaluate_reports_the_success_per_goal_shape_of_each_task(tmp_path, monkeypatch, capsys):
    """Task i's goal shape is the env's draw at seed + i (lerobot-eval's seeding): drawn once, kept
    beside the run and read back; the summary and the printed table count successes per shape."""
    import gym_deformable  # noqa: F401  (registers the ids)
    import gymnasium as gym
    from gym_deformable.fingerprint import simulation_fingerprint

    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation.checkpoint import EPISODE_SHAPES_FILE, FINGERPRINT_FILE

    monkeypatch.setattr(lerobot_runs, "_run_logged", lambda cmd, *args, **kwargs: _fake_eval_info(cmd))
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    args = _two_tasks_args(ckpt, tmp_path, "--no-imitation", "--seed=7")
    here = simulation_fingerprint()
    assert cli_main(args) == 0
    printed = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    for obj, task_id in (("rope", "gym_deformable/Rope-v0"), ("ring", "gym_deformable/RopeRing-v0")):
        env = gym.make(task_id).unwrapped
        shapes = []
        for seed in (7, 8):
            env.reset(seed=seed)
            shapes.append(env.task_plan.shape)
        env.close()
        if obj == "rope":
            rope_shapes = shapes
        by_shape = summary[obj]["success_by_shape"]
        assert set(by_shape) == set(shapes)
        for shape in set(shapes):  # the fake run solved its first task only
            tasks, solved = shapes.count(shape), int(shapes[0] == shape)
            assert (by_shape[shape]["n_tasks"], by_shape[shape]["successes"]) == (tasks, solved)
            assert f"| {obj} | {shape} | {solved} / {tasks} |" in printed
        beside = json.loads((tmp_path / "eval" / obj / EPISODE_SHAPES_FILE).read_text())
        assert beside == {
            "seed": 7,
            "n_tasks": 2,
            "goal_shapes": None,
            "simulation_fingerprint": here,
            "shapes": shapes,
        }
    # read back, not drawn again: planted shapes come back; a record of other tasks, or one drawn
    # by another simulation build, is not used
    record = tmp_path / "eval" / "rope" / EPISODE_SHAPES_FILE
    planted = {
        "seed": 7,
        "n_tasks": 2,
        "goal_shapes": None,
        "simulation_fingerprint": here,
        "shapes": ["N", "N"],
    }
    record.write_text(json.dumps(planted))
    assert cli_main(args) == 0
    rope = json.loads((tmp_path / "summary.json").read_text())["rope"]
    assert rope["success_by_shape"] == {"N": {"n_tasks": 2, "successes": 1, "success_rate": 0.5}}
    for stale in ({"seed": 8}, {"simulation_fingerprint": "0" * 16}, {"simulation_fingerprint": None}):
        record.write_text(json.dumps({**planted, **stale}))
        assert cli_main(args) == 0
        assert json.loads(record.read_text()) == {**planted, "shapes": rope_shapes}
        drawn = json.loads((tmp_path / "summary.json").read_text())["rope"]["success_by_shape"]
        assert drawn == summary["rope"]["success_by_shape"]
    # episodes run by another build: the shapes are still drawn (by this one), and that is said
    assert "another simulation build" not in capsys.readouterr().err
    (tmp_path / "eval" / "rope" / FINGERPRINT_FILE).write_text("0" * 16 + "\n")
    record.unlink()
    assert cli_main(args) == 0
    assert "episodes ran on another simulation build (fingerprint 0000000000000000" in capsys.readouterr().err
    assert json.loads(record.read_text())["shapes"] == rope_shapes


def test_compare_by_shape_pairs_the_runs_within_each_goal_shape(tmp_path, capsys):
    """--by-shape repeats compare's table per goal shape, each task's shape drawn at its seed."""
    import gym_deformable  # noqa: F401  (registers the ids)
    import gymnasium as gym

    from lerobot_graph_transporter.cli import main as cli_main

    env = gym.make("gym_deformable/Rope-v0").unwrapped
    shapes = []
    for seed in range(7, 13):
        env.reset(seed=seed)
        shapes.append(env.task_plan.shape)
    env.close()
    a = [True, False, True, True, False, False]
    b = [False, False, True, True, True, True]
    for label, successes in (("a", a), ("b", b)):
        summary = {"seed": 7, "objects": ["rope"], "rope": {"episode_successes": successes}}
        (tmp_path / f"{label}.json").write_text(json.dumps(summary))
    runs = [f"a={tmp_path / 'a.json'}", f"b={tmp_path / 'b.json'}"]
    assert cli_main(["compare", *runs]) == 0
    assert "Paired per goal shape" not in capsys.readouterr().out
    assert cli_main(["compare", *runs, "--by-shape"]) == 0
    table = capsys.readouterr().out
    for shape in set(shapes):
        pick = [i for i, s in enumerate(shapes) if s == shape]
        only_b = sum(b[i] and not a[i] for i in pick)
        only_a = sum(a[i] and not b[i] for i in pick)
        assert f"| rope | {shape} | a (reference) | {sum(a[i] for i in pick)} / {len(pick)} | | | |" in table
        row = f"| rope | {shape} | b | {sum(b[i] for i in pick)} / {len(pick)} | {only_b} | {only_a} |"
        assert row in table
    assert table.count("| rope | ") == 2 + 2 * len(set(shapes))


def test_compare_by_shape_keeps_a_folder_runs_task_shapes_beside_it(tmp_path, capsys, monkeypatch):
    """For lerobot-eval folders the shapes are drawn once, kept beside the reference's run, and read
    back by the next comparison (no env reset then)."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.demonstrations import episodes
    from lerobot_graph_transporter.evaluation.checkpoint import EPISODE_SHAPES_FILE, EVAL_SEED

    successes = {"a": [True, False, True], "b": [False, False, True]}
    for label, solved in successes.items():
        (tmp_path / label / "rope").mkdir(parents=True)
        metrics = {"successes": solved, "sum_rewards": [-4.0] * len(solved)}
        info = {"per_task": [{"metrics": metrics}]}
        (tmp_path / label / "rope" / "eval_info.json").write_text(json.dumps(info))
    runs = [f"a={tmp_path / 'a'}", f"b={tmp_path / 'b'}", "--by-shape"]
    assert cli_main(["compare", *runs]) == 0
    first = capsys.readouterr().out
    kept = json.loads((tmp_path / "a" / "rope" / EPISODE_SHAPES_FILE).read_text())
    assert kept["seed"] == EVAL_SEED and len(kept["shapes"]) == 3
    assert kept["shapes"] == [episodes.goal_shape_at("rope", EVAL_SEED + i) for i in range(3)]

    def no_reset(*args, **kwargs):
        raise AssertionError("the kept shapes should have been read, not drawn again")

    monkeypatch.setattr(episodes, "goal_shape_at", no_reset)
    assert cli_main(["compare", *runs]) == 0
    assert capsys.readouterr().out == first


def test_evaluate_goal_shapes_measures_the_imitation_error_on_those_shapes_frames(tmp_path, monkeypatch):
    """With --goal-shapes the summary's errors are the frame-weighted errors of the split's frames
    of those shapes; a cache from before the errors per shape is measured again, not misread."""
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import checkpoint as checkpoint_module

    calls = []

    def fake_imitation(*args, **kwargs):
        calls.append(kwargs)
        by_shape = {
            "N": {"e_pick": 0.3, "e_place": 0.4, "n_frames": 1},
            "V": {"e_pick": 0.1, "e_place": 0.1, "n_frames": 3},
            "line": {"e_pick": 0.0, "e_place": 0.0, "n_frames": 4},
        }
        return {
            "rope": {"e_pick": 0.075, "e_place": 0.0875, "n_frames": 8, "by_shape": by_shape},
            "ring": {
                "e_pick": 0.2,
                "e_place": 0.2,
                "n_frames": 2,
                "by_shape": {"circle": {"e_pick": 0.2, "e_place": 0.2, "n_frames": 2}},
            },
        }

    def fake_run_logged(cmd, log_path, echo, threads=None, label="", progress=None):
        _fake_eval_info(cmd)

    _fake_imitation_means(monkeypatch, checkpoint_module, fake_imitation)
    monkeypatch.setattr(lerobot_runs, "_run_logged", fake_run_logged)
    ckpt = _checkpoint_files(tmp_path / "ckpt")
    # a cache written before errors per shape existed
    old_cache = {"rope": {"e_pick": 0.5, "e_place": 0.5, "n_frames": 8}}
    (tmp_path / "imitation_test.json").write_text(json.dumps(old_cache))
    args = _two_tasks_args(ckpt, tmp_path, "--dataset.root=data", "--objects", "rope")
    assert cli_main([*args, "--goal-shapes", "N", "V"]) == 0
    assert len(calls) == 1  # the old cache lacked the shapes' errors
    rope = json.loads((tmp_path / "summary_goal_shapes_V_N.json").read_text())["rope"]
    assert rope["n_frames"] == 4
    assert rope["e_pick"] == pytest.approx((0.3 + 3 * 0.1) / 4)
    assert rope["e_place"] == pytest.approx((0.4 + 0.3) / 4)
    # the usual tasks keep the whole split's errors, from the cache now holding both
    assert cli_main(args) == 0 and len(calls) == 1
    rope = json.loads((tmp_path / "summary.json").read_text())["rope"]
    assert (rope["e_pick"], rope["n_frames"]) == (0.075, 8)
    # a shape with no frame in the split: n/a, not zero
    assert cli_main([*args, "--goal-shapes", "L"]) == 0
    assert "e_pick" not in json.loads((tmp_path / "summary_goal_shapes_L.json").read_text())["rope"]


def test_logged_runs_get_their_thread_cap_and_label(tmp_path, capsys):
    """The cap reaches the child's environment (torch reads it at start-up), echoed lines carry
    the run's name so that side-by-side logs stay readable, and long metric lines are echoed whole."""
    probe = (
        "import os; print('OSError: torchcodec noise'); e = os.environ; "
        "print('INFO ot_train.py step:1 threads', e['OMP_NUM_THREADS'], e['MKL_NUM_THREADS'], "
        "'x' * 250, 'place_px_error:7.5')"
    )
    log = tmp_path / "probe.log"
    lerobot_runs._run_logged([sys.executable, "-c", probe], log, echo=True, threads=1, label="graph")
    assert "OSError: torchcodec noise" in log.read_text()
    assert "step:1 threads 1 1" in log.read_text()
    # progress only, from its step on, to its last metric
    assert capsys.readouterr().out == f"    [graph] step:1 threads 1 1 {'x' * 250} place_px_error:7.5\n"


def test_logged_runs_get_a_temp_folder_of_their_own_removed_after(tmp_path, monkeypatch):
    """LeRobot's tools leave a tmp*.json at every policy-config load: a run's temp files go to a
    folder of its own inside the usual temp folder, and that folder goes when the run ends."""
    import tempfile

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    probe = "import tempfile; print('left', tempfile.NamedTemporaryFile(delete=False, suffix='.json').name)"
    log = tmp_path / "probe.log"
    lerobot_runs._run_logged([sys.executable, "-c", probe], log, echo=False)
    left = Path(log.read_text().split("left ")[1].strip())
    assert left.parent.parent == temp and not left.exists()
    assert sorted(temp.iterdir()) == []


def test_echoed_training_lines_say_their_exact_step_and_the_time_left(tmp_path, capsys):
    """A run resumed at step 1,000 logging every 500 of 3,000: LeRobot prints "2K" for 1,500,
    the echo counts on from the start step and prices the steps left at the line's own pace."""
    line = "print('INFO step:{} loss:1.0 updt_s:1.100 data_s:0.100')"
    probe = "; ".join(line.format(step) for step in ("2K", "2K", "2K", "3K"))
    schedule = lerobot_runs.TrainingSchedule(first_step=1000, steps=3000, log_freq=500)
    lerobot_runs._run_logged(
        [sys.executable, "-c", probe],
        tmp_path / "t.log",
        echo=True,
        label="graph",
        progress=lerobot_runs.training_progress(schedule),
    )
    notes = [line.split("data_s:0.100")[1] for line in capsys.readouterr().out.splitlines()]
    assert notes == [  # none on the first line (start-up); then 1,000 steps left at 1.2 s: 20 min,
        " (step 1500 of 3000)",  # then 10 min; none at the end
        " (step 2000 of 3000, about 20 min left)",
        " (step 2500 of 3000, about 10 min left)",
        " (step 3000 of 3000)",
    ]
    assert schedule.note(2, "step:2K loss:1.0 updt_s:0.6 data_s:0.0") == (
        " (step 2000 of 3000, about 10 min left)"
    )
    assert lerobot_runs.TrainingSchedule(0, 20000, 100).note(2, "updt_s:1.0") == (
        " (step 200 of 20000, about 5 h 30 min left)"
    )  # 19,800 s


def test_echoed_eval_lines_show_the_batch_bar_each_tenth_and_the_finished_bar_once(tmp_path, capsys):
    """lerobot-eval's tqdm bar is redrawn in place with carriage returns: the echo makes lines of
    it, one each time another tenth of the batches is done (every batch of 4 here), none for the
    start, the redraws or tqdm's closing redraw of the finished bar."""
    frames = [
        (0, "?", ""),
        (0, "?", "100.0"),
        (1, "00:03", "100.0"),
        (1, "00:03", "100.0"),
        (2, "00:02", "50.0"),
        (3, "00:01", "33.3"),
        (4, "00:00", "50.0"),
        (4, "00:00", "50.0"),
    ]
    bars = "".join(
        f"Stepping through eval batches: {25 * d}%|##| {d}/4 [00:0{d}<{left}, 1.00s/it"
        + (f", running_success_rate={rate}%" if rate else "")
        + "]\r"
        for d, left, rate in frames
    )
    probe = f"import sys; sys.stdout.write({bars!r}); print('INFO step:1 is not a training line here')"
    log = tmp_path / "rope.log"
    lerobot_runs._run_logged(
        [sys.executable, "-c", probe],
        log,
        echo=True,
        label="graph_transporter/rope",
        progress=lerobot_runs.eval_progress(),
    )
    prefix = "    [graph_transporter/rope] lerobot-eval: batch"
    assert capsys.readouterr().out.splitlines() == [
        f"{prefix} 1 of 4, success so far 100.0 %, 00:01 spent, about 00:03 left",
        f"{prefix} 2 of 4, success so far 50.0 %, 00:02 spent, about 00:02 left",
        f"{prefix} 3 of 4, success so far 33.3 %, 00:03 spent, about 00:01 left",
        f"{prefix} 4 of 4, success so far 50.0 %, 00:04 spent",
    ]
    kept = log.read_text().splitlines()[1:]  # after the command line: every frame, one per line
    assert sum(line.startswith("Stepping through eval batches") for line in kept) == len(frames)


def test_side_by_side_trains_every_run_and_raises_a_failure_after_the_rest(trained, tiny_dataset, capsys):
    """One run failing neither stops nor hides the others; its error is raised once all end."""
    copy = trained.parent / "side_by_side"
    shutil.copytree(trained, copy, symlinks=True)
    cfg_path = copy / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["output_dir"] = str(copy)
    cfg_path.write_text(json.dumps(cfg))
    common = _tiny_run(tiny_dataset, seed=1)
    runs = {
        "resumed": dict(train_dir=copy, policy_args=SMALL, **common),
        "broken": dict(
            train_dir=trained.parent / "broken", policy_args=[*SMALL, "--policy.knn=99"], **common
        ),
    }
    with pytest.raises(RuntimeError, match="lerobot-train failed"):
        lerobot_runs.train_side_by_side(runs, jobs=2)
    assert lerobot_runs.trained_steps(copy) == 4
    assert "[broken] training failed" in capsys.readouterr().out
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        lerobot_runs.train_side_by_side(runs, jobs=0)
