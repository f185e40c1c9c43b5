"""Imitation error of a trained policy on a dataset split (the paper's Table I)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from gym_deformable import camera
from gym_deformable.tasks import goal_shapes_for

from lerobot_graph_transporter.demonstrations.generate import (
    SIDECAR,
    VIDEO_BACKEND,
    episode_goal_shapes,
    load_sidecar,
)
from lerobot_graph_transporter.evaluation.metrics import imitation_error
from lerobot_graph_transporter.inference_overrides import InferenceOverrides


def load_policy(path: str | Path, device: str = "cpu", overrides: InferenceOverrides | None = None):
    """A checkpoint folder (``.../pretrained_model``) or a Hub repo id, with its pre- and
    postprocessor (the latter turns the policy's output into env actions), acting with
    ``overrides`` in place of the checkpoint's own settings."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_graph_transporter.modeling_graph_transporter import GraphTransporterPolicy, load_config

    # Loaded straight onto ``device``, not the one saved in the checkpoint: a run trained on
    # cuda:1 loads on a one-GPU or CPU machine without touching that GPU.
    config = load_config(str(path))
    config.device = device
    policy = GraphTransporterPolicy.from_pretrained(str(path), config=config)
    (overrides or InferenceOverrides()).apply(policy.config)
    policy.to(device).eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(path),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, preprocessor, postprocessor


def training_data(policy_path: str | Path) -> tuple[Path, list[int] | None] | None:
    """The ``--dataset.root`` and ``--dataset.episodes`` (None: every episode) a checkpoint was
    trained on, from lerobot-train's ``train_config.json`` beside it; None where that is not
    recorded (a Hub repo id). A download names the trainer's own paths, which the caller then
    finds missing here; a relative root is read from the folder the training ran in. Trained on a
    ``--dataset.repo_id`` alone, the root is this machine's copy of it, where LeRobot keeps one
    (``_copy_of``); None where there is none."""
    config = Path(policy_path) / "train_config.json"
    if not config.is_file():
        return None
    try:
        recorded = json.loads(config.read_text())
        dataset = recorded.get("dataset") or {}
        root, episodes = dataset.get("root"), dataset.get("episodes")
        repo_id, revision = dataset.get("repo_id"), dataset.get("revision")
    except (json.JSONDecodeError, AttributeError):
        return None
    if root:
        root = _as_trained(Path(root), Path(policy_path), recorded.get("output_dir"))
    elif not isinstance(repo_id, str) or (root := _copy_of(repo_id, revision)) is None:
        return None
    return root, None if episodes is None else [int(e) for e in episodes]


def _copy_of(repo_id: str, revision: str | None) -> Path | None:
    """Where LeRobot reads a dataset named by repo id alone (no ``root``), as it looks: a local
    one under ``$HF_LEROBOT_HOME/<repo_id>``, else the revision's snapshot (LeRobot's codebase
    version by default, the tag ``push_to_hub`` sets) in its Hub cache. Only a copy holding our
    sidecar counts: the tasks of a dataset without one cannot be told."""
    from huggingface_hub import try_to_load_from_cache
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.utils import constants

    local = constants.HF_LEROBOT_HOME / repo_id
    if (local / SIDECAR).is_file():
        return local
    try:
        cached = try_to_load_from_cache(
            repo_id,
            SIDECAR,
            cache_dir=constants.HF_LEROBOT_HUB_CACHE,
            revision=revision or CODEBASE_VERSION,
            repo_type="dataset",
        )
    except ValueError:  # not a repo id the Hub would take
        return None
    if not isinstance(cached, str):  # not cached (None) or cached as missing on the Hub
        return None
    return Path(cached).parents[len(Path(SIDECAR).parts) - 1]


def _as_trained(root: Path, policy_path: Path, output_dir: str | None) -> Path:
    """A relative ``--dataset.root`` as lerobot-train saw it: from the folder it ran in, which is
    where the checkpoint's path ends in the recorded (equally relative) ``--output_dir`` (a
    checkpoint lives in ``<output_dir>/checkpoints/<step>/pretrained_model``); from here where
    that cannot be told (a checkpoint moved out of its run folder)."""
    if root.is_absolute() or not output_dir or Path(output_dir).is_absolute():
        return root
    tail = Path(output_dir).parts
    for folder in policy_path.resolve().parents:
        if folder.parts[-len(tail) :] == tail:
            return Path(*folder.parts[: -len(tail)]) / root
    return root


def seen_in_training(policy_path: str | Path, root: str | Path, split: str) -> list[int]:
    """Episodes of ``root``'s ``split`` whose task the checkpoint was trained on: the same object
    and env seed (and goal shape, where both datasets record it) among its training episodes, in
    any dataset made by ``generate`` (a copy, a merge, another rendering of the same tasks). An
    error measured on them is not a held-out one: ``lerobot-train`` without ``--dataset.episodes``
    trains on every split. Empty where the training data is not recorded or no longer there."""
    return _seen(training_data(policy_path), root, split)


def _seen(trained: tuple[Path, list[int] | None] | None, root: str | Path, split: str) -> list[int]:
    if trained is None or not (trained[0] / SIDECAR).is_file():
        return []
    train_root, train_episodes = trained
    chosen = None if train_episodes is None else set(train_episodes)
    shapes: dict[tuple[str, int], set] = {}
    for e in load_sidecar(train_root)["episodes"]:
        if chosen is None or e["episode_index"] in chosen:
            shapes.setdefault((e["object"], e["seed"]), set()).add(e.get("goal_shape"))
    seen = []
    for e in load_sidecar(Path(root))["episodes"]:
        theirs = shapes.get((e["object"], e["seed"]))
        if e["split"] != split or theirs is None:
            continue
        if e.get("goal_shape") is None or None in theirs or e["goal_shape"] in theirs:
            seen.append(e["episode_index"])
    return sorted(seen)


def warn_if_seen_in_training(policy_path: str | Path, root: str | Path, split: str, n_episodes: int) -> None:
    """Say so on stderr when a split measured as held out holds tasks the checkpoint trained on."""
    trained = training_data(policy_path)  # read once, for the check and the message
    if split == "train" or not (seen := _seen(trained, root, split)):
        return
    train_root, train_episodes = trained
    which = "every episode" if train_episodes is None else "the episodes it lists"
    print(
        f"warning: {len(seen)} of the {n_episodes} {split} episodes of {root} are tasks {policy_path} "
        f"was trained on (its train_config.json: {train_root}, {which}), so their imitation error is "
        "not a held-out one; train on the train split alone: "
        f'--dataset.episodes="$(graph-transporter episodes --root {train_root} --split train)"',
        file=sys.stderr,
        flush=True,
    )


FRAME_FIELDS = ("pick", "place", "episode", "shape")


@torch.no_grad()
def frame_errors(
    policy_path: str | Path,
    root: str | Path,
    repo_id: str,
    split: str = "test",
    batch_size: int = 16,
    device: str = "cpu",
    progress: bool = True,
    overrides: InferenceOverrides | None = None,
) -> dict[str, dict[str, list]]:
    """``{object: {"pick", "place", "episode", "shape"}}``: each frame's errors, its episode and
    goal shape, in the dataset's frame order, so that two checkpoints can be paired frame by frame
    (and resampled by episode, whose frames are not independent)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    sidecar = load_sidecar(Path(root))
    episode_object = {e["episode_index"]: e["object"] for e in sidecar["episodes"] if e["split"] == split}
    if not episode_object:
        raise ValueError(f"{root} has no episodes in split {split!r}")
    warn_if_seen_in_training(policy_path, root, split, len(episode_object))
    episode_shape = episode_goal_shapes(Path(root), split, progress=progress)
    policy, preprocessor, _ = load_policy(policy_path, device, overrides)
    dataset = LeRobotDataset(repo_id, root=root, episodes=sorted(episode_object), video_backend=VIDEO_BACKEND)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    frames: dict[str, dict[str, list]] = {}
    for batch in tqdm(loader, desc=f"imitation error ({split})", disable=not progress):
        episodes = [int(i) for i in batch["episode_index"]]
        oracle = batch["action"].numpy()
        inputs = preprocessor(dict(batch))
        predicted = policy.select_action(inputs).cpu().numpy()
        height, width = batch[policy.config.image_key].shape[-2:]  # square: the grid of the images
        e_pick = imitation_error(
            camera.table_to_pixel(predicted[:, :2], height),
            camera.table_to_pixel(oracle[:, :2], height),
            height,
            width,
        )
        e_place = imitation_error(
            camera.table_to_pixel(predicted[:, 2:], height),
            camera.table_to_pixel(oracle[:, 2:], height),
            height,
            width,
        )
        for ep, pick, place in zip(episodes, e_pick, e_place, strict=True):
            mine = frames.setdefault(episode_object[ep], {k: [] for k in FRAME_FIELDS})
            mine["pick"].append(float(pick))
            mine["place"].append(float(place))
            mine["episode"].append(ep)
            mine["shape"].append(episode_shape[ep])
    return frames


def evaluate_imitation(*args, **kwargs) -> dict[str, dict]:
    """``{object: {"e_pick", "e_place", "n_frames", "by_shape": {shape: {"e_pick", "e_place",
    "n_frames"}}}}`` over every frame of the split, and over the frames of each goal shape (where
    a model fails is mostly which goals, docs/benchmarks.md section 3). Arguments: those of
    :func:`frame_errors`."""
    return imitation_means(frame_errors(*args, **kwargs))


def imitation_means(per_frame: dict[str, dict[str, list]]) -> dict[str, dict]:
    """:func:`evaluate_imitation`'s figures from :func:`frame_errors`' frames."""

    def mean(pick: np.ndarray, place: np.ndarray) -> dict:
        return {"e_pick": float(pick.mean()), "e_place": float(place.mean()), "n_frames": len(pick)}

    out = {}
    for obj, frames in per_frame.items():
        pick, place, shapes = (np.asarray(frames[k]) for k in ("pick", "place", "shape"))
        order = goal_shapes_for(obj == "ring")  # the env's order of the object's shapes
        mine = sorted(set(frames["shape"]), key=order.index)
        out[obj] = {
            **mean(pick, place),
            "by_shape": {shape: mean(pick[shapes == shape], place[shapes == shape]) for shape in mine},
        }
    return out


def errors_of_shapes(errors: dict, shapes: tuple[str, ...]) -> dict | None:
    """One object's ``evaluate_imitation`` entry restricted to the frames of ``shapes``
    (frame-weighted, as over the whole split); None when the split has no frame of them, or
    ``errors`` was measured before the errors per shape were (no ``by_shape``)."""
    if "by_shape" not in errors:
        return None
    parts = [errors["by_shape"][s] for s in shapes if s in errors["by_shape"]]
    frames = sum(p["n_frames"] for p in parts)
    if not frames:
        return None
    return {
        "e_pick": sum(p["e_pick"] * p["n_frames"] for p in parts) / frames,
        "e_place": sum(p["e_place"] * p["n_frames"] for p in parts) / frames,
        "n_frames": frames,
    }
