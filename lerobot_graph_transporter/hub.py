"""Hugging Face Hub: the model card of a pushed checkpoint and the dataset push with its card.

Uploads themselves go through LeRobot (``push_model_to_hub``, ``LeRobotDataset.push_to_hub``);
what is ours is the text that tells the next user what they are looking at.
"""

from __future__ import annotations

import json
from pathlib import Path

PAPER_URL = "https://arxiv.org/abs/2302.10445"
CITATION = """@inproceedings{deng2023graphtransporter,
  title={Graph-Transporter: A Graph-based Learning Method for
         Goal-Conditioned Deformable Object Rearranging Task},
  author={Deng, Yuhong and Xia, Chongkun and Wang, Xueqian and Chen, Lipeng},
  year={2023},
  eprint={2302.10445},
  archivePrefix={arXiv}
}"""
INSTALL = "pip install lerobot_policy_graph_transporter"


CHECKPOINT_HINT = (
    "pass a folder holding config.json and model.safetensors (lerobot-train writes them to "
    "<output_dir>/checkpoints/last/pretrained_model) or a Hub repo id user/name"
)


def _looks_local(path: str) -> bool:
    return Path(path).exists() or path.startswith((".", "/", "~")) or path.count("/") != 1


def check_local_checkpoint(path: str | Path, needs_config: bool = True) -> None:
    """Clear errors for a local checkpoint that is missing, incomplete or from other settings.

    Hub repo ids pass through untouched (huggingface_hub reports those)."""
    text = str(path)
    if not _looks_local(text):
        return
    folder = Path(text).expanduser()
    if not folder.is_dir():
        raise FileNotFoundError(f"no checkpoint at {folder}: {CHECKPOINT_HINT}")
    missing = [n for n in ("config.json", "model.safetensors") if not (folder / n).is_file()]
    if not needs_config and "config.json" in missing:
        missing.remove("config.json")
    if missing:
        raise FileNotFoundError(f"checkpoint {folder} lacks {', '.join(missing)}: {CHECKPOINT_HINT}")
    if needs_config:
        check_config_fields(json.loads((folder / "config.json").read_text()), folder / "config.json")


def check_config_fields(config: dict, where: Path | str) -> None:
    """Unknown fields and invalid values, named, before draccus's terser messages."""
    import dataclasses

    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    if config.get("type") not in (None, "graph_transporter"):
        raise ValueError(f"{where} is a {config.get('type')!r} policy, not graph_transporter")
    known = {f.name for f in dataclasses.fields(GraphTransporterConfig)} | {"type"}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ValueError(
            f"{where} has fields this version of lerobot_policy_graph_transporter does not know: "
            f"{unknown}. It was written by another version: install that version, or remove the "
            "fields if you know they are unused."
        )
    simple = {
        k: v
        for k, v in config.items()
        if k in known and k != "type" and isinstance(v, (int, float, str, bool)) and not k.startswith("_")
    }
    try:
        GraphTransporterConfig(**simple)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: {e}") from e


def find_metrics(start: Path | None) -> dict | None:
    """``results.json`` (from ``graph-transporter reproduce``) in ``start`` or up to 3 parents."""
    if start is None:
        return None
    start = Path(start).resolve()
    for folder in [start, *list(start.parents)[:3]]:
        candidate = folder / "results.json"
        if candidate.is_file():
            try:
                return json.loads(candidate.read_text())
            except json.JSONDecodeError:
                return None
    return None


def model_card_text(
    repo_id: str | None,
    config,
    dataset_repo_id: str | None,
    train_summary: dict | None = None,
    metrics: dict | None = None,
) -> str:
    """A model card naming the plugin, how to install it, the eval commands, data, config, metrics."""
    model = "Graph-Transporter" if config.use_graph else "Transporter without graph (the paper's baseline)"
    repo = repo_id or "<user>/<model>"
    lines = [
        f"# {model} for goal-conditioned rope and rope-ring rearrangement",
        "",
        f"A [LeRobot](https://github.com/huggingface/lerobot) policy of type `graph_transporter` "
        f"from the plugin `lerobot_policy_graph_transporter`, after Deng et al., "
        f"[Graph-Transporter]({PAPER_URL}). From a top-down image of a rope or rope ring and a goal "
        "image it predicts one suction pick-and-place on the table.",
        "",
        "## Use",
        "",
        "```bash",
        INSTALL,
        f"lerobot-eval --policy.path={repo} --env.type=deformable --env.task=Rope-v0 --eval.n_episodes=100",
        f"lerobot-eval --policy.path={repo} --env.type=deformable --env.task=RopeRing-v0 "
        "--eval.n_episodes=100",
        "```",
        "",
        "The plugin registers the policy and the `deformable` PyBullet env with LeRobot on install; no "
        "`--policy.discover_packages_path` is needed.",
        "",
        "## Training data",
        "",
        f"- Dataset: `{dataset_repo_id or 'unknown'}` (oracle demonstrations from "
        "`graph-transporter generate`; the train split only)",
        "",
        "## Training configuration",
        "",
        "| setting | value |",
        "|---|---|",
        f"| use_graph | {config.use_graph} |",
        f"| keypoint_source | {config.keypoint_source} |",
        f"| num_keypoints | {config.num_keypoints} |",
        f"| crop_size | {config.crop_size} |",
        f"| fcn_width x depth | {config.fcn_width} x {config.fcn_depth} |",
        f"| optimizer | Adam, lr {config.optimizer_lr} |",
    ]
    for key, value in (train_summary or {}).items():
        lines.append(f"| {key} | {value} |")
    lines += ["", "## Metrics", ""]
    model_key = "graph_transporter" if config.use_graph else "baseline"
    ours = (metrics or {}).get(model_key)
    if ours:
        lines += [
            "| object | e_pick | e_place | success within 20 actions | tasks |",
            "|---|---|---|---|---|",
        ]
        for obj, r in ours.items():
            rate = r.get("success_rate")
            lines.append(
                f"| {obj} | {_num(r.get('e_pick'))} | {_num(r.get('e_place'))} | "
                f"{'n/a' if rate is None else f'{100 * rate:.0f} %'} | {r.get('n_tasks') or 'n/a'} |"
            )
        lines += [
            "",
            "Measured with `graph-transporter reproduce` (imitation error on the test split, "
            "success with `lerobot-eval` on held-out tasks).",
        ]
    else:
        lines += [
            "Not measured for this checkpoint yet. Measure with `graph-transporter imitation "
            f"--policy.path={repo} --dataset.root=...` and the `lerobot-eval` commands above.",
        ]
    lines += ["", "## Citation", "", "```bibtex", CITATION, "```", ""]
    return "\n".join(lines)


def _num(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def dataset_card_kwargs(root: Path) -> dict:
    """Text for LeRobot's dataset card template: the env, the split and how it was made."""
    from lerobot_graph_transporter.demonstrations.generate import load_sidecar
    from lerobot_graph_transporter.demonstrations.plan import OBJECTS

    sidecar = load_sidecar(root)
    counts: dict[str, dict[str, int]] = {}
    for e in sidecar["episodes"]:
        counts.setdefault(e["object"], {}).setdefault(e["split"], 0)
        counts[e["object"]][e["split"]] += 1
    rows = "\n".join(
        f"| {obj} | {c.get('train', 0)} | {c.get('val', 0)} | {c.get('test', 0)} |"
        for obj, c in counts.items()
    )
    plan = sidecar["plan"]
    command, notes = f"graph-transporter generate --tasks-per-object {plan['tasks_per_object']}", []
    command += f" --seed {plan['seed']}"
    if plan.get("objects") and tuple(plan["objects"]) != OBJECTS:
        command += f" --objects {' '.join(plan['objects'])}"
    if plan.get("goal_shapes"):
        command += f" --goal-shapes {' '.join(plan['goal_shapes'])}"
    if plan.get("bead_colors", "uniform") != "uniform":
        command += f" --bead-colors {plan['bead_colors']}"
        notes.append("beads in their own hues")
    if plan.get("behaviour_policy"):
        command += f" --policy.path {plan['behaviour_policy']}"
        notes.append("DAgger rollouts labelled by the oracle")
    made_with = f"`{command}`" + (f" ({'; '.join(notes)})" if notes else "")
    if sidecar.get("sources"):
        made_with += (
            ", then `graph-transporter merge` of "
            + ", ".join(f"`{s['root']}`" for s in sidecar["sources"])
            + " (each episode's `source` in `meta/graph_transporter.json`)"
        )
    description = f"""Oracle demonstrations for goal-conditioned rearrangement of a rope (24 beads) and a rope
ring (32 beads) in PyBullet, after [Graph-Transporter]({PAPER_URL}). Each episode is one task: a
crumpled start and a goal shape (rope: line, L, V, N, random; ring: circle, square, moved, random).
Each frame is one suction pick-and-place by an xArm6 chosen by the paper's oracle (Algorithm 1).

Features: `observation.images.top` (current top-down RGB), `observation.images.goal` (goal RGB),
`observation.environment_state` (bead positions, see `gym_deformable.state`), `action` =
`[pick_x, pick_y, place_x, place_y]` in metres on the table.

| object | train | val | test |
|---|---|---|---|
{rows}

The object and split of every episode are in `meta/graph_transporter.json` (`graph-transporter
episodes --split train` lists one split for `--dataset.episodes`). Made with {made_with}
({sidecar["skipped"]} tasks skipped as already solved, {sidecar["dropped"]} dropped as unsolved by the
oracle).
Install the env with `{INSTALL}`; evaluate a policy with `lerobot-eval --env.type=deformable`."""
    return {"dataset_description": description, "paper": PAPER_URL, "citation_bibtex": CITATION}


def push_dataset(root: Path, repo_id: str, private: bool = False) -> str:
    """Publish a generated dataset through LeRobot's own ``push_to_hub``, with our card text."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_graph_transporter.demonstrations.generate import VIDEO_BACKEND

    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    dataset.push_to_hub(
        private=private,
        tags=["graph-transporter", "deformable", "rope", "pybullet"],
        **dataset_card_kwargs(Path(root)),
    )
    return f"https://huggingface.co/datasets/{repo_id}"
