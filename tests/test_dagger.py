"""DAgger data: a checkpoint's rollouts labelled by the oracle, and their merge with demonstrations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_REPO_ID

from lerobot_graph_transporter.cli import main as cli_main
from lerobot_graph_transporter.demonstrations.dagger import Behaviour, PolicyActor
from lerobot_graph_transporter.demonstrations.episodes import run_task
from lerobot_graph_transporter.demonstrations.generate import episodes_of, generate, load_sidecar, merge
from lerobot_graph_transporter.demonstrations.plan import GenerationPlan, TaskSpec
from lerobot_graph_transporter.inference_overrides import InferenceOverrides


@pytest.fixture(scope="module")
def checkpoint(trained):
    return str(trained / "checkpoints" / "last" / "pretrained_model")


@pytest.fixture(scope="module")
def rollouts(checkpoint, tmp_path_factory):
    """2 rope tasks acted by the tiny checkpoint, 4 actions at most, all train split."""
    root = tmp_path_factory.mktemp("dagger") / "rollouts"
    plan = GenerationPlan(
        tasks_per_object=2,
        objects=("rope",),
        seed=5,
        val_fraction=0,
        test_fraction=0,
        max_actions=4,
        behaviour_policy=checkpoint,
    )
    report = generate(root, TINY_REPO_ID, plan, workers=1, progress=False)
    (root.parent / "summary.txt").write_text(report.summary())
    return root


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(TINY_REPO_ID, root=root)


def test_rollouts_follow_the_policy_and_carry_the_oracles_labels(rollouts, checkpoint):
    from gym_deformable.env import DeformableEnv

    sidecar, ds = load_sidecar(rollouts), _load(rollouts)
    assert "DAgger" in (rollouts / "sequence_lengths.md").read_text()
    summary = (rollouts.parent / "summary.txt").read_text()
    solved = sum(e["solved"] for e in sidecar["episodes"])
    assert f"the policy solved {solved} of 2" in summary and "dropped" not in summary
    assert sidecar["plan"]["behaviour_policy"] == checkpoint
    episodes = sidecar["episodes"]
    assert len(episodes) == 2 and all(e["split"] == "train" for e in episodes)
    # a 3-step model does not solve the rope in 4 actions; the rollout is kept anyway
    assert any(not e["solved"] for e in episodes)
    actor, env = PolicyActor(checkpoint), DeformableEnv(object="rope")
    for e in episodes:
        ep = ds.meta.episodes[e["episode_index"]]
        start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        assert stop - start == e["n_actions"]
        obs, _ = env.reset(seed=e["seed"])
        actor.reset()
        moved_apart = False
        for i in range(start, stop):
            recorded = (ds[i]["observation.images.top"].permute(1, 2, 0).numpy() * 255).round()
            assert np.array_equal(obs["pixels"]["top"], recorded.astype(np.uint8)), f"frame {i - start}"
            oracle = np.asarray(env.oracle_action(), dtype=np.float32)
            assert np.allclose(ds[i]["action"].numpy(), oracle, atol=1e-6)  # the label: the oracle's
            executed = actor(obs)  # the state sequence: the policy's
            moved_apart |= not np.allclose(executed, oracle, atol=1e-3)
            obs, _, _, _, info = env.step(executed)
        assert moved_apart, "the policy's actions should differ from the oracle's labels"
        assert info["distance"] == pytest.approx(e["final_distance"], abs=1e-6)
    env.close()


def test_full_oracle_share_reproduces_the_oracles_demonstration(checkpoint):
    task = TaskSpec(index=0, object="rope", split="train", seed=42)
    demo = run_task(task, max_actions=20)
    mixed = run_task(task, max_actions=20, behaviour=Behaviour(checkpoint, oracle_share=1.0))
    assert demo.status == mixed.status == "kept" and demo.solved and mixed.solved
    assert np.array_equal(demo.actions, mixed.actions) and np.array_equal(demo.top, mixed.top)


def test_demonstrations_and_rollouts_merge_with_their_splits(rollouts, tiny_dataset, tmp_path):
    merged = tmp_path / "combined"
    argv = ["merge", str(tiny_dataset), str(rollouts), "--root", str(merged), "--repo-id", "test/combined"]
    assert cli_main(argv) == 0
    demo, dagger, combined = load_sidecar(tiny_dataset), load_sidecar(rollouts), load_sidecar(merged)
    n_demo = len(demo["episodes"])
    assert [e["source"] for e in combined["episodes"]] == [0] * n_demo + [1] * len(dagger["episodes"])
    assert [s["plan"] for s in combined["sources"]] == [demo["plan"], dagger["plan"]]
    # held-out splits stay those of the demonstrations; the rollouts join the train split
    assert episodes_of(merged, "test") == episodes_of(tiny_dataset, "test")
    assert episodes_of(merged, "train") == episodes_of(tiny_dataset, "train") + [
        n_demo + i for i in range(len(dagger["episodes"]))
    ]
    ds, rolled = _load(merged), _load(rollouts)
    assert ds.num_episodes == n_demo + 2
    offset = len(ds) - len(rolled)
    for i in range(len(rolled)):
        assert torch.equal(ds[offset + i]["action"], rolled[i]["action"])
    from lerobot_graph_transporter.hub import dataset_card_kwargs

    card = dataset_card_kwargs(merged)["dataset_description"]
    assert "graph-transporter merge" in card and str(rollouts) in card
    assert "DAgger" in dataset_card_kwargs(rollouts)["dataset_description"]
    assert "DAgger" not in dataset_card_kwargs(tiny_dataset)["dataset_description"]
    with pytest.raises(ValueError, match="listed twice"):
        merge([rollouts, rollouts], tmp_path / "again", "test/again")


def test_bad_dagger_settings_are_refused(tmp_path, checkpoint, capsys):
    with pytest.raises(ValueError, match="oracle-share"):
        GenerationPlan(behaviour_policy=checkpoint, oracle_share=1.5)
    with pytest.raises(ValueError, match="oracle-share"):
        GenerationPlan(behaviour_policy=checkpoint, oracle_share=float("nan"))
    with pytest.raises(ValueError, match="need --policy.path"):
        GenerationPlan(inference_masks="pick_only")
    with pytest.raises(ValueError, match="inference_masks"):
        GenerationPlan(behaviour_policy=checkpoint, inference_masks="sometimes")
    root = tmp_path / "never"
    argv = ["generate", "--root", str(root), "--tasks-per-object", "1", "--no-progress"]
    assert cli_main([*argv, "--policy.path", str(tmp_path / "missing")]) == 2
    assert "not a loadable graph_transporter checkpoint" in capsys.readouterr().err
    assert not root.exists()
    assert cli_main([*argv, "--oracle-share", "0.5"]) == 2
    assert "need --policy.path" in capsys.readouterr().err


def test_rollouts_can_act_with_inference_settings(checkpoint, tmp_path):
    """The flags reach the acting policy: the recorded states are those such an actor visits.
    Three settings at once (one rollout, which is most of this test's time); each is a field of
    the plan and of the actor's config, checked one by one."""
    from gym_deformable.env import DeformableEnv

    settings = {"test_time_augmentation": "dihedral", "place_source": "chain", "pick_prior": "chain"}

    root = tmp_path / "rollouts"
    argv = ["generate", "--root", str(root), "--repo-id", TINY_REPO_ID, "--tasks-per-object", "1"]
    argv += ["--objects", "rope", "--val-fraction", "0", "--test-fraction", "0", "--seed", "9"]
    argv += ["--policy.path", checkpoint, "--no-progress"]
    for name, value in settings.items():
        argv += [f"--policy.{name}", value]
    assert cli_main(argv) == 0
    sidecar, ds = load_sidecar(root), _load(root)
    assert all(sidecar["plan"][name] == value for name, value in settings.items())
    (episode,) = sidecar["episodes"]
    actor = PolicyActor(checkpoint, InferenceOverrides(**settings))
    assert all(getattr(actor.policy.config, name) == value for name, value in settings.items())
    plain = PolicyActor(checkpoint)
    env = DeformableEnv(object="rope")
    obs, _ = env.reset(seed=episode["seed"])
    actor.reset()
    differs = False
    for i in range(episode["n_actions"]):
        recorded = (ds[i]["observation.images.top"].permute(1, 2, 0).numpy() * 255).round()
        assert np.array_equal(obs["pixels"]["top"], recorded.astype(np.uint8)), f"frame {i}"
        action = actor(obs)
        differs |= not np.allclose(action, plain(obs))
        obs, *_ = env.step(action)
    env.close()
    assert differs  # the settings changed what the checkpoint did
    name, value = next(iter(settings.items()))
    with pytest.raises(ValueError, match="need --policy.path"):
        GenerationPlan(**{name: value})
    with pytest.raises(ValueError, match=f"{name} must be one of"):
        GenerationPlan(behaviour_policy=checkpoint, **{name: "octagonal"})
