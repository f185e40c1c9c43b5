"""The two measurements of one checkpoint: imitation error on a split and lerobot-eval success.

``reproduce`` runs them for each model it trains, and ``graph-transporter evaluate`` for any
checkpoint (one made by plain ``lerobot-train --config_path=configs/...``, say), with the same
held-out task seed, so that the numbers are comparable with docs/results.md. Both parts are
cached on disk, so an interrupted evaluation resumes where it stopped.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gym_deformable.fingerprint import simulation_fingerprint

from lerobot_graph_transporter.atomic_files import write_text_atomically
from lerobot_graph_transporter.demonstrations.generate import SIDECAR, dataset_digest
from lerobot_graph_transporter.evaluation import lerobot_runs
from lerobot_graph_transporter.evaluation.imitation import frame_errors, imitation_means
from lerobot_graph_transporter.evaluation.protocol import ENV_TASKS, EVAL_SEED
from lerobot_graph_transporter.folder_lock import hold_folder
from lerobot_graph_transporter.inference_overrides import InferenceOverrides

FINGERPRINT_FILE = "simulation_fingerprint.txt"
"""Beside each object's lerobot-eval output: ``gym_deformable.fingerprint`` of the install that ran it."""


GOAL_SHAPES_FILE = "goal_shapes.json"
"""Beside an object's lerobot-eval output made with ``--env.goal_shapes``: those shapes (none: all)."""


BEAD_COLORS_FILE = "bead_colors.txt"
"""Beside an object's lerobot-eval output made with ``--env.bead_colors`` other than uniform: that value."""


def recorded_bead_colors(eval_output: Path) -> str:
    """How an object's lerobot-eval output rendered its beads (``uniform`` when nothing says otherwise)."""
    path = Path(eval_output) / BEAD_COLORS_FILE
    return path.read_text().strip() if path.is_file() else "uniform"


def recorded_goal_shapes(eval_output: Path) -> list[str] | None:
    """The goal shapes an object's lerobot-eval output was drawn from, None for the usual mix."""
    path = Path(eval_output) / GOAL_SHAPES_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def recorded_fingerprint(eval_output: Path) -> str | None:
    """The simulation fingerprint kept beside one object's lerobot-eval output, None if there is none."""
    path = Path(eval_output) / FINGERPRINT_FILE
    return path.read_text().strip() if path.is_file() else None


@contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    if threads is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def imitation_errors(
    checkpoint: Path,
    dataset_root: Path,
    repo_id: str,
    cache: Path,
    split: str = "test",
    device: str = "cpu",
    progress: bool = True,
    overrides: InferenceOverrides | None = None,
    threads: int | None = None,
    per_shape: bool = False,
    frames: bool = False,
) -> dict[str, dict]:
    """``{object: {e_pick, e_place, n_frames, by_shape}}`` on ``split``, kept in the JSON file
    ``cache`` (reused when it exists, unless ``per_shape`` asks for the per-goal-shape errors a
    cache written before they were measured lacks, and the dataset is there to measure them); it
    runs in this process, its torch threads capped to ``threads``. The dataset measured on is
    recorded beside the cache (``dataset_record``); given another one, the cache is not reused as
    its measurement: that is an error (caches from before the record are taken as they are).
    Every frame's errors go beside it too (``frames_record``), for pairing two checkpoints frame
    by frame; ``frames`` measures again a cache written before they were kept. Two settings that
    differ in goal shapes alone share one cache: one measures, the other waits and reads it."""
    lock = f".{cache.name}.lock"
    with hold_folder(cache.parent, "imitation", lock, wait_for=f"the imitation cache {cache}"):
        digest = _dataset_digest(dataset_root)
        if cache.exists():
            theirs = recorded_dataset(cache) if digest is not None else None
            if theirs is not None and theirs["digest"] != digest:
                raise ValueError(
                    f"{cache} holds the imitation error measured on another dataset ({theirs['root']}, "
                    f"{theirs['repo_id']}) than {dataset_root}: evaluate into another --output-dir, "
                    "or remove it"
                )
            cached = json.loads(cache.read_text())
            shapes_kept = not per_shape or all("by_shape" in e for e in cached.values())
            frames_kept = not frames or frames_record(cache).is_file()
            if dataset_root is None or (shapes_kept and frames_kept):
                return cached
        print(f"imitation error of {checkpoint} on the {split} split", flush=True)
        with _torch_threads(threads):
            per_frame = frame_errors(
                checkpoint,
                dataset_root,
                repo_id,
                split,
                device=device,
                progress=progress,
                overrides=overrides,
            )
        errors = imitation_means(per_frame)
        # The cache last: once it is there, so are the files beside it (each written whole).
        write_text_atomically(frames_record(cache), json.dumps(per_frame))
        if digest is not None:
            record = {"root": str(dataset_root), "repo_id": repo_id, "digest": digest}
            write_text_atomically(dataset_record(cache), json.dumps(record, indent=2))
        write_text_atomically(cache, json.dumps(errors, indent=2))
        return errors


def dataset_record(cache: Path) -> Path:
    """Beside an imitation cache: which dataset it was measured on (``generate.dataset_digest``)."""
    return cache.with_name(cache.stem + ".dataset.json")


def recorded_dataset(cache: Path) -> dict | None:
    """``{"root", "repo_id", "digest"}`` of the dataset an imitation cache was measured on; None
    for a cache written before that was recorded."""
    record = dataset_record(cache)
    return json.loads(record.read_text()) if record.is_file() else None


def frames_record(cache: Path) -> Path:
    """Beside an imitation cache: each frame's errors, episode and goal shape (``imitation.frame_errors``)."""
    return cache.with_name(cache.stem + ".frames.json")


def recorded_frames(cache: Path) -> dict[str, dict[str, list]] | None:
    """The frames kept beside an imitation cache; None for a cache written before they were kept."""
    path = frames_record(cache)
    return json.loads(path.read_text()) if path.is_file() else None


def _dataset_digest(dataset_root: Path | None) -> str | None:
    """``generate.dataset_digest`` of a dataset made by ``generate``; None without one."""
    if dataset_root is None or not (Path(dataset_root) / SIDECAR).is_file():
        return None
    return dataset_digest(dataset_root)


def held_out_success(
    checkpoint: Path,
    obj: str,
    out: Path,
    eval_episodes: int,
    seed: int = EVAL_SEED,
    eval_batch_size: int = 2,
    device: str = "cpu",
    progress: bool = True,
    overrides: InferenceOverrides | None = None,
    threads: int | None = None,
    label: str | None = None,
    goal_shapes: tuple[str, ...] | None = None,
    bead_colors: str = "uniform",
) -> dict:
    """``lerobot-eval`` of one object on ``eval_episodes`` held-out tasks from ``seed``, in the
    folder ``out`` (reused when it holds lerobot-eval's result), with the simulation fingerprint
    of the install that ran it kept beside it; ``label``: ``lerobot_runs.evaluate``'s.
    ``goal_shapes``: tasks whose goals are drawn from those shapes only (``--env.goal_shapes``;
    other tasks than the usual ones, so ``out`` must be a folder of their own). ``bead_colors``:
    the env's rendering (``--env.bead_colors``; the same tasks, but images another model reads)."""
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be >= 1, got {eval_episodes}")
    task = ENV_TASKS[obj]
    done = eval_done(out)
    asked = None if goal_shapes is None else list(goal_shapes)
    if done and (recorded := recorded_goal_shapes(out)) != asked:
        raise ValueError(
            f"{out} holds tasks of goal shapes {recorded or 'all'}, not {asked or 'all'}; remove it to re-run"
        )
    if done and (colors := recorded_bead_colors(out)) != bead_colors:
        raise ValueError(
            f"{out} holds episodes with bead_colors={colors}, not {bead_colors}; remove it to re-run"
        )
    if not done:
        print(f"lerobot-eval {checkpoint} on {task}: {eval_episodes} held-out tasks", flush=True)
    summary = lerobot_runs.evaluate(
        out,
        checkpoint,
        task,
        eval_episodes,
        seed=seed,
        batch_size=eval_batch_size,
        device=device,
        echo=progress,
        policy_overrides=(overrides or InferenceOverrides()).given() or None,
        threads=threads,
        label=label,
        env_overrides={
            **({} if goal_shapes is None else {"goal_shapes": "[" + ",".join(goal_shapes) + "]"}),
            **({} if bead_colors == "uniform" else {"bead_colors": bead_colors}),
        }
        or None,
    )
    if summary["n_tasks"] != eval_episodes:
        raise ValueError(
            f"{out} holds {summary['n_tasks']} episodes, not {eval_episodes}; remove it to re-run"
        )
    # Which simulation made these episodes: this install's when they were run now; reused ones
    # keep the digest written beside them (none for folders older than the digest).
    if not done:
        (out / FINGERPRINT_FILE).write_text(simulation_fingerprint() + "\n")
        if asked is not None:
            (out / GOAL_SHAPES_FILE).write_text(json.dumps(asked) + "\n")
        if bead_colors != "uniform":
            (out / BEAD_COLORS_FILE).write_text(bead_colors + "\n")
    summary["simulation_fingerprint"] = recorded_fingerprint(out)
    summary["goal_shapes"] = asked  # what the folder records: checked above, or written just now
    summary["bead_colors"] = bead_colors
    return summary


EPISODE_SHAPES_FILE = "episode_goal_shapes.json"
"""Beside an object's lerobot-eval output: the goal shape of each of its tasks (drawn once)."""


def episode_shapes(
    obj: str,
    out: Path,
    n_tasks: int,
    seed: int = EVAL_SEED,
    goal_shapes: tuple[str, ...] | None = None,
    progress: bool = True,
) -> list[str]:
    """The goal shape of each of the ``n_tasks`` held-out tasks of ``out``'s lerobot-eval run.

    lerobot-eval resets task ``i`` with seed ``seed + i`` and keeps no shape, so the env is reset
    at those seeds (with ``goal_shapes``, as the run drew them; about 0.3 s a task) and the
    shapes are kept beside the run, to be read back when seed, count, shapes and the simulation
    build that drew them match (another build may retry a goal draw and so give another shape)."""
    from tqdm.auto import tqdm

    from lerobot_graph_transporter.demonstrations.episodes import goal_shape_at

    path = Path(out) / EPISODE_SHAPES_FILE
    asked = None if goal_shapes is None else list(goal_shapes)
    here = simulation_fingerprint()
    key = {"seed": seed, "n_tasks": n_tasks, "goal_shapes": asked, "simulation_fingerprint": here}
    if path.is_file():
        cached = json.loads(path.read_text())
        if {k: cached.get(k) for k in key} == key:
            return cached["shapes"]
    if (ran := recorded_fingerprint(out)) is not None and ran != here:
        print(
            f"warning: {out}'s episodes ran on another simulation build (fingerprint {ran}, this one "
            f"{here}): their goal shapes are drawn by this one, which agrees unless a goal draw was retried",
            file=sys.stderr,
        )
    seeds = range(seed, seed + n_tasks)
    shapes = [
        goal_shape_at(obj, s, goal_shapes)
        for s in tqdm(seeds, desc=f"{obj}: goal shapes of the tasks (env resets)", disable=not progress)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**key, "shapes": shapes}) + "\n")
    return shapes


def success_by_shape(obj: str, successes: list[bool], shapes: list[str]) -> dict[str, dict]:
    """``{shape: {n_tasks, successes, success_rate}}`` in the env's order of shapes: which task
    families a checkpoint fails on (a shape no task drew is left out)."""
    from gym_deformable.tasks import goal_shapes_for

    if len(successes) != len(shapes):
        raise ValueError(f"{len(successes)} episodes but {len(shapes)} goal shapes")
    out = {}
    for shape in goal_shapes_for(obj == "ring"):
        solved = [bool(ok) for ok, s in zip(successes, shapes, strict=True) if s == shape]
        if solved:
            k = sum(solved)
            out[shape] = {"n_tasks": len(solved), "successes": k, "success_rate": k / len(solved)}
    return out


def add_success_by_shape(
    obj: str, out: Path, summary: dict, seed: int = EVAL_SEED, progress: bool = True
) -> dict:
    """``summary`` (``held_out_success``'s, of the run in ``out``) with its ``success_by_shape``;
    in the calling process, not beside a run in flight (one env per object per process)."""
    shapes = episode_shapes(
        obj,
        out,
        summary["n_tasks"],
        seed,
        None if summary.get("goal_shapes") is None else tuple(summary["goal_shapes"]),
        progress=progress,
    )
    return {**summary, "success_by_shape": success_by_shape(obj, summary["episode_successes"], shapes)}


def eval_done(out: Path) -> bool:
    """Whether ``out`` holds a finished lerobot-eval run (``held_out_success`` then only reads it)."""
    return (Path(out) / "eval_info.json").exists()
