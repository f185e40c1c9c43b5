"""Sharing on the Hub, tested at the huggingface_hub boundary (no network), and safe loading."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub
import pytest
import torch
from conftest import BIN, TINY_REPO_ID, run_tool

from lerobot_graph_transporter.hub import model_card_text
from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy


class FakeHub:
    """Records what would be sent: every file of every upload_folder call, and cards."""

    def __init__(self, monkeypatch):
        self.files: dict[str, bytes] = {}
        self.repos: list[tuple[str, str]] = []
        self.cards: list[str] = []
        hub = self

        def create_repo(self_api, repo_id, *args, repo_type=None, **kwargs):
            hub.repos.append((repo_id, repo_type or "model"))
            return SimpleNamespace(repo_id=repo_id)

        def upload_folder(self_api, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kw):
            from huggingface_hub.utils import filter_repo_objects

            root = Path(folder_path)
            paths = [str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()]
            for rel in filter_repo_objects(
                paths, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns
            ):
                hub.files[rel] = (root / rel).read_bytes()
            url = SimpleNamespace(url=f"https://huggingface.co/{repo_id}")
            return SimpleNamespace(repo_url=url, commit_url=url.url, oid="0" * 40)

        def refuse(*args, **kwargs):
            raise AssertionError("unexpected network call")

        monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
        monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
        monkeypatch.setattr(huggingface_hub.HfApi, "create_tag", lambda *a, **k: None)
        monkeypatch.setattr(huggingface_hub.HfApi, "delete_tag", lambda *a, **k: None)
        monkeypatch.setattr(huggingface_hub.HfApi, "upload_file", refuse)
        monkeypatch.setattr(
            huggingface_hub.DatasetCard,
            "push_to_hub",
            lambda card, *a, **k: hub.cards.append(str(card)),
        )


def test_push_sends_a_complete_checkpoint_with_a_real_card(trained, monkeypatch):
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.factory import make_pre_post_processors

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    hub = FakeHub(monkeypatch)
    policy = GraphTransporterPolicy.from_pretrained(ckpt)
    policy.config.repo_id = "user/graph-transporter"
    cfg = TrainPipelineConfig.from_pretrained(ckpt)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    policy.push_model_to_hub(cfg)
    pre.push_to_hub("user/graph-transporter")
    post.push_to_hub("user/graph-transporter")

    local = {p.name for p in ckpt.iterdir()}
    assert set(hub.files) == local | {"README.md"}
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} <= set(hub.files)
    card = hub.files["README.md"].decode()
    assert "pip install lerobot_policy_graph_transporter" in card
    assert (
        "lerobot-eval --policy.path=user/graph-transporter --env.type=deformable --env.task=Rope-v0" in card
    )
    assert "--env.task=RopeRing-v0" in card
    assert TINY_REPO_ID in card
    assert "| use_graph | True |" in card and "| steps | 3 |" in card
    assert "library_name: lerobot" in card
    assert "real robot" not in card.lower()
    assert all(repo == "user/graph-transporter" for repo, _ in hub.repos)


def test_model_card_lists_measured_metrics():
    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    metrics = {
        "graph_transporter": {
            "rope": {"e_pick": 0.031, "e_place": 0.02, "success_rate": 0.81, "n_tasks": 100}
        }
    }
    text = model_card_text("u/m", GraphTransporterConfig(), "u/d", {"steps": 10}, metrics)
    assert "| rope | 0.031 | 0.020 | 81 % | 100 |" in text
    assert "Not measured" in model_card_text("u/m", GraphTransporterConfig(), "u/d", {}, None)


def test_dataset_push_goes_through_lerobot_with_our_card(tiny_dataset, monkeypatch):
    from lerobot_graph_transporter.hub import push_dataset

    hub = FakeHub(monkeypatch)
    url = push_dataset(tiny_dataset, "user/rope-demos")
    assert url.endswith("user/rope-demos")
    assert ("user/rope-demos", "dataset") in hub.repos
    assert {"meta/info.json", "meta/graph_transporter.json", "sequence_lengths.png"} <= set(hub.files)
    assert any(f.startswith("data/") and f.endswith(".parquet") for f in hub.files)
    assert len(hub.cards) == 1
    card = hub.cards[0]
    assert "| rope | 1 | 1 | 1 |" in card and "| ring | 1 | 1 | 1 |" in card
    assert "xArm6" in card and "lerobot-eval --env.type=deformable" in card


def _hub_cache_with(ckpt: Path, cache: Path, repo_id: str) -> None:
    """Lay a checkpoint out as huggingface_hub's cache does after a download."""
    commit = "a" * 40
    repo_dir = cache / f"models--{repo_id.replace('/', '--')}"
    snapshot = repo_dir / "snapshots" / commit
    snapshot.mkdir(parents=True)
    for f in ckpt.iterdir():
        shutil.copy(f, snapshot / f.name)
    (repo_dir / "refs").mkdir()
    (repo_dir / "refs" / "main").write_text(commit)


def test_a_repo_id_the_offline_cache_lacks_is_named_with_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError) as missing:
        GraphTransporterPolicy.from_pretrained("user/not-cached", cache_dir=tmp_path)
    assert "user/not-cached is no local checkpoint folder" in str(missing.value)
    assert "HF_HUB_OFFLINE=1" in str(missing.value)


def test_a_repo_id_in_the_cache_loads_the_same_config_and_leaves_no_temp_file(tmp_path, monkeypatch):
    import tempfile

    from lerobot.configs.policies import PreTrainedConfig
    from test_policy import small_config

    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    cfg = small_config(knn=3, inference_masks="pick_only")
    GraphTransporterPolicy(cfg).save_pretrained(tmp_path / "ckpt")
    cache = tmp_path / "hf_cache"
    _hub_cache_with(tmp_path / "ckpt", cache, "user/graph-transporter")
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    loaded = GraphTransporterPolicy.from_pretrained("user/graph-transporter", cache_dir=cache)
    assert loaded.config == cfg
    assert GraphTransporterConfig.from_pretrained("user/graph-transporter", cache_dir=cache) == cfg
    assert sorted(temp.iterdir()) == []
    assert PreTrainedConfig.from_pretrained("user/graph-transporter", cache_dir=cache) == cfg
    assert len(list(temp.iterdir())) == 1  # the check sees a leak: LeRobot's loader leaves one


def test_lerobot_eval_loads_a_repo_id_offline_from_the_cache(trained, tmp_path):
    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    cache = tmp_path / "hf_cache"
    _hub_cache_with(ckpt, cache, "user/graph-transporter")
    cmd = [
        str(BIN / "lerobot-eval"),
        "--policy.path=user/graph-transporter",
        "--env.type=deformable",
        "--env.task=Rope-v0",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    run_tool(cmd, HF_HUB_CACHE=str(cache), HF_HOME=str(tmp_path / "hf_home"))
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def _copy_checkpoint(trained: Path, dest: Path) -> Path:
    shutil.copytree(trained / "checkpoints" / "last" / "pretrained_model", dest)
    return dest


def test_missing_or_incomplete_checkpoints_say_what_to_do(trained, tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at .*config.json and model.safetensors"):
        GraphTransporterPolicy.from_pretrained(tmp_path / "nowhere")
    broken = _copy_checkpoint(trained, tmp_path / "broken")
    (broken / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="lacks model.safetensors"):
        GraphTransporterPolicy.from_pretrained(broken)


def test_unknown_or_invalid_config_fields_are_named(trained, tmp_path):
    unknown = _copy_checkpoint(trained, tmp_path / "unknown")
    cfg = json.loads((unknown / "config.json").read_text())
    (unknown / "config.json").write_text(json.dumps({**cfg, "graph_layers": 3}))
    with pytest.raises(ValueError, match=r"does not know: \['graph_layers'\]"):
        GraphTransporterPolicy.from_pretrained(unknown)
    invalid = _copy_checkpoint(trained, tmp_path / "invalid")
    (invalid / "config.json").write_text(json.dumps({**cfg, "crop_size": 15}))
    with pytest.raises(ValueError, match="crop_size must be even"):
        GraphTransporterPolicy.from_pretrained(invalid)


def test_images_of_another_size_are_refused_clearly(trained):
    policy = GraphTransporterPolicy.from_pretrained(trained / "checkpoints" / "last" / "pretrained_model")
    batch = {
        "observation.images.top": torch.rand(1, 3, 64, 64),
        "observation.images.goal": torch.rand(1, 3, 64, 64),
    }
    with pytest.raises(ValueError, match="trained on"):
        policy.select_action(batch)
    with pytest.raises(KeyError, match="observation.images.goal"):
        policy.select_action({"observation.images.top": torch.rand(1, 3, 64, 64)})


def test_model_card_names_the_model_and_its_settings_from_the_config():
    """The card of a baseline says so in its title and lists the baseline's metrics; the table's
    settings are the config's own (width and depth, in that order)."""
    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    metrics = {
        "graph_transporter": {"rope": {"e_pick": 0.5, "e_place": 0.5, "success_rate": 0.1, "n_tasks": 4}},
        "baseline": {"rope": {"e_pick": 0.25, "e_place": 0.125, "success_rate": 0.5, "n_tasks": 4}},
    }
    baseline = GraphTransporterConfig(use_graph=False, fcn_width=8, fcn_depth=3)
    text = model_card_text("u/m", baseline, "u/d", {}, metrics)
    assert text.startswith("# Transporter without graph (the paper's baseline) for goal-conditioned")
    assert "| fcn_width x depth | 8 x 3 |" in text and "| use_graph | False |" in text
    assert "| rope | 0.250 | 0.125 | 50 % | 4 |" in text and "0.500" not in text
    graph = model_card_text("u/m", GraphTransporterConfig(), "u/d", {}, metrics)
    assert graph.startswith("# Graph-Transporter for goal-conditioned")


def test_model_card_metrics_are_found_in_the_run_folder_or_up_to_three_above(tmp_path):
    """push_model_to_hub looks for reproduce's results.json from the training run's output_dir
    (reproduce trains in <out>/train/<model>): there or 1, 2 or 3 folders up, no further."""
    from lerobot_graph_transporter.hub import find_metrics

    results = {"graph_transporter": {"rope": {"e_pick": 0.1}}}
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "results.json").write_text(json.dumps(results))
    deep = tmp_path / "a" / "b" / "c" / "d" / "e"
    deep.mkdir(parents=True)
    assert find_metrics(tmp_path / "a") == results
    assert find_metrics(tmp_path / "a" / "b" / "c" / "d") == results  # 3 folders up
    assert find_metrics(deep) is None  # 4 up: another run's, not this one's
    assert find_metrics(None) is None
    (tmp_path / "a" / "results.json").write_text("{half written")
    assert find_metrics(tmp_path / "a" / "b") is None


def test_a_local_checkpoint_is_checked_before_loading(tmp_path, monkeypatch):
    """On hand-made folders: a missing config.json is named unless the caller brings its own config
    (from_pretrained(path, config=...)), another policy's config, an unknown field and an invalid
    value are named as such, and a bare name with no "/" is a local folder (a Hub id is
    user/name), reported as missing."""
    from lerobot_graph_transporter.hub import check_local_checkpoint

    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="lacks config.json"):
        check_local_checkpoint(ckpt)
    check_local_checkpoint(ckpt, needs_config=False)
    (ckpt / "config.json").write_text(json.dumps({"type": "act"}))
    with pytest.raises(ValueError, match="is a 'act' policy, not graph_transporter"):
        check_local_checkpoint(ckpt)
    (ckpt / "config.json").write_text(json.dumps({"type": "graph_transporter", "fcn_widht": 8}))
    with pytest.raises(ValueError, match=r"does not know: \['fcn_widht'\]"):
        check_local_checkpoint(ckpt)
    (ckpt / "config.json").write_text(json.dumps({"type": "graph_transporter", "fcn_width": 0}))
    with pytest.raises(ValueError, match="config.json: fcn_width must be a positive integer, got 0"):
        check_local_checkpoint(ckpt)
    (ckpt / "config.json").write_text(json.dumps({"type": "graph_transporter"}))
    check_local_checkpoint(ckpt)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoint at nowhere"):
        check_local_checkpoint("nowhere")
    check_local_checkpoint("user/model")  # a Hub id: left to huggingface_hub


def test_dataset_card_counts_each_objects_splits_and_the_tasks_left_out(tmp_path):
    """The card's split table and its skipped and dropped counts, on a hand-made sidecar whose
    splits all differ (the tiny dataset has one episode in each)."""
    from lerobot_graph_transporter.demonstrations.generate import SIDECAR
    from lerobot_graph_transporter.hub import dataset_card_kwargs

    splits = {"rope": ["train"] * 3 + ["val"] * 2 + ["test"], "ring": ["train", "test", "test"]}
    episodes = [{"object": obj, "split": split} for obj, names in splits.items() for split in names]
    sidecar = {"plan": {"tasks_per_object": 6, "seed": 3}, "episodes": episodes, "skipped": 4, "dropped": 1}
    (tmp_path / SIDECAR).parent.mkdir(parents=True)
    (tmp_path / SIDECAR).write_text(json.dumps(sidecar))
    card = dataset_card_kwargs(tmp_path)["dataset_description"]
    assert "| rope | 3 | 2 | 1 |" in card and "| ring | 1 | 0 | 2 |" in card
    assert "(4 tasks skipped as already solved, 1 dropped as unsolved" in card
    assert "`graph-transporter generate --tasks-per-object 6 --seed 3`" in card
