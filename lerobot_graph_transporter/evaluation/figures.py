"""Figures of a reproduction: learning curves, keypoints and heat maps, success vs actions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from lerobot_graph_transporter.evaluation import lerobot_runs
from lerobot_graph_transporter.evaluation.results import MODEL_TITLES, OBJECTS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curves(train_logs: dict[str, Path], out: Path) -> Path | None:
    plt = _plt()
    curves = {m: lerobot_runs.learning_curve(p) for m, p in train_logs.items()}
    if not any(curves.values()):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for model, pts in curves.items():
        if not pts:
            continue
        steps = [p["step"] for p in pts]
        axes[0].plot(steps, [p["loss"] for p in pts], label=MODEL_TITLES.get(model, model))
        if "pick_px_error" in pts[0]:
            axes[1].plot(steps, [p.get("pick_px_error", np.nan) for p in pts], label=f"{model} pick")
            axes[1].plot(steps, [p.get("place_px_error", np.nan) for p in pts], "--", label=f"{model} place")
    axes[0].set(xlabel="step", ylabel="training loss", title="Loss")
    axes[1].set(xlabel="step", ylabel="pixels", title="Training argmax error")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def success_vs_actions(
    ours: dict, out: Path, max_actions: int = 20, titles: dict[str, str] | None = None
) -> Path | None:
    """Share of tasks solved within k actions, for k = 1..20 (cumulative): one panel per object,
    one colour per model, the legend below (row titles are long; ``titles`` adds to ``MODEL_TITLES``)."""
    plt = _plt()
    titles = {**MODEL_TITLES, **(titles or {})}
    objects = [obj for obj in OBJECTS if any("episode_actions" in r.get(obj, {}) for r in ours.values())]
    if not objects:
        return None
    models = [m for m in ours if any("episode_actions" in ours[m].get(obj, {}) for obj in objects)]
    fig, axes = plt.subplots(
        1,
        len(objects),
        figsize=(10, 3.2 + 0.2 * len(models)),
        sharey=True,
        layout="constrained",
        squeeze=False,
    )
    ks = np.arange(1, max_actions + 1)
    for ax, obj in zip(axes[0], objects, strict=True):
        for i, model in enumerate(models):
            r = ours[model].get(obj, {})
            if "episode_actions" not in r:
                continue
            actions = np.asarray(r["episode_actions"])
            ok = np.asarray(r["episode_successes"], dtype=bool)
            curve = [(ok & (actions <= k)).mean() for k in ks]
            # Titles are markdown (results.md); the legend is plain text, so no backticks.
            ax.plot(ks, curve, color=f"C{i % 10}", label=titles.get(model, model).replace("`", ""))
        ax.set(xlabel="actions", title=f"{obj}: success within k actions", ylim=(0, 1))
    axes[0][0].set_ylabel("success rate")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", fontsize=7, ncol=1)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


@torch.no_grad()
def keypoints_and_heatmaps(
    checkpoint: Path, root: Path, repo_id: str, out: Path, device: str, n: int = 4
) -> Path:
    """Test images with the policy's keypoints, its pick and place maps and the oracle's action."""
    from gym_deformable import camera
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_graph_transporter.demonstrations.generate import VIDEO_BACKEND, episodes_of
    from lerobot_graph_transporter.evaluation.imitation import load_policy

    plt = _plt()
    policy, preprocessor, _ = load_policy(checkpoint, device)
    test = episodes_of(root, "test") or episodes_of(root)
    dataset = LeRobotDataset(repo_id, root=root, episodes=test[:n], video_backend=VIDEO_BACKEND)
    items = [dataset[int(i)] for i in np.linspace(0, len(dataset) - 1, min(n, len(dataset))).astype(int)]
    batch = preprocessor(torch.utils.data.default_collate(items))
    pick_p, place_p, pick_rc, place_rc = policy.heatmaps(batch)
    kp_current, kp_goal = policy.keypoints(batch)
    cur = batch[policy.config.image_key].cpu().permute(0, 2, 3, 1).numpy()
    goal = batch[policy.config.goal_image_key].cpu().permute(0, 2, 3, 1).numpy()
    h, w = cur.shape[1:3]
    fig, axes = plt.subplots(len(items), 4, figsize=(10, 2.6 * len(items)), squeeze=False)
    for i, item in enumerate(items):
        oracle = camera.table_to_pixel(item["action"].numpy().reshape(2, 2))
        for j, (img, title) in enumerate([(cur[i], "current"), (goal[i], "goal")]):
            axes[i, j].imshow(img)
            kps = kp_current if j == 0 else kp_goal
            if kps is not None:
                k = kps[i].cpu().numpy()
                axes[i, j].scatter(
                    (k[:, 0] + 1) / 2 * w, (k[:, 1] + 1) / 2 * h, s=12, c="yellow", edgecolors="k"
                )
            axes[i, j].set_title(f"{title} + keypoints", fontsize=8)
        axes[i, 2].imshow(cur[i])
        axes[i, 2].imshow(pick_p[i].cpu().numpy(), alpha=0.6, cmap="magma")
        axes[i, 2].scatter([oracle[0, 1]], [oracle[0, 0]], marker="x", c="cyan", label="oracle")
        axes[i, 2].scatter(
            [pick_rc[i, 1].item() + 0.5],
            [pick_rc[i, 0].item() + 0.5],
            marker="+",
            c="lime",
            label="ours",
        )
        axes[i, 2].set_title("pick map", fontsize=8)
        axes[i, 3].imshow(goal[i])
        axes[i, 3].imshow(place_p[i].cpu().numpy(), alpha=0.6, cmap="magma")
        axes[i, 3].scatter([oracle[1, 1]], [oracle[1, 0]], marker="x", c="cyan")
        axes[i, 3].scatter([place_rc[i, 1].item() + 0.5], [place_rc[i, 0].item() + 0.5], marker="+", c="lime")
        axes[i, 3].set_title("place map", fontsize=8)
        for ax in axes[i]:
            ax.set_axis_off()
    axes[0, 2].legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def make_all(
    output_dir: Path,
    root: Path,
    repo_id: str,
    checkpoints: dict[str, Path],
    ours: dict,
    figure_dir: Path,
    device: str,
    titles: dict[str, str] | None = None,
) -> list[Path]:
    figure_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    logs = {m: output_dir / "train" / f"{m}.log" for m in checkpoints}
    for path in (
        learning_curves(logs, figure_dir / "learning_curves.png"),
        success_vs_actions(ours, figure_dir / "success_vs_actions.png", titles=titles),
    ):
        if path:
            paths.append(path)
    for model, ckpt in checkpoints.items():
        paths.append(
            keypoints_and_heatmaps(ckpt, root, repo_id, figure_dir / f"heatmaps_{model}.png", device)
        )
    return paths
