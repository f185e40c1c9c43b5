"""``graph-transporter generate``: oracle demonstrations as a LeRobotDataset (v3, image features).

Layout on disk, for ``--root out/ds``:
- ``out/ds/``: the LeRobotDataset (``LeRobotDataset(repo_id, root="out/ds")``), with our
  bookkeeping in ``meta/graph_transporter.json`` (object, split, seed, goal shape of every
  episode) and the sequence-length figure ``sequence_lengths.png`` / ``sequence_lengths.md``.
- ``out/ds.episodes/``: one file per finished task plus ``plan.json``. This is what makes a run
  resumable; it can be deleted once the dataset is complete.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import shutil
import sys
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from gym_deformable.fingerprint import simulation_fingerprint

from lerobot_graph_transporter.demonstrations.dagger import Behaviour, actor_for
from lerobot_graph_transporter.demonstrations.episodes import (
    STATUS_DROPPED,
    STATUS_KEPT,
    episode_path,
    finished_indices,
    load_episode_file,
    load_episode_meta,
    run_task,
    save_episode_file,
)
from lerobot_graph_transporter.demonstrations.plan import (
    TASK_TEXT,
    GenerationPlan,
    TaskSpec,
    parse_range,
)
from lerobot_graph_transporter.folder_lock import hold_folder

SIDECAR = "meta/graph_transporter.json"
FINGERPRINTS_FILE = "simulation_fingerprints.txt"
"""In the staging folder: ``gym_deformable.fingerprint`` of every build that ran tasks there."""
# Our datasets hold image features, never videos; naming the decoder spares LeRobot a probe of
# torchcodec (which fails loudly on machines without FFmpeg libraries).
VIDEO_BACKEND = "pyav"
FPS = 2  # one frame per pick-and-place; matches the env's render_fps


def dataset_features() -> dict:
    from gym_deformable.camera import IMAGE_SIZE
    from gym_deformable.state import ENV_STATE_DIM

    image = {
        "dtype": "image",
        "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
        "names": ["height", "width", "channels"],
    }
    return {
        "observation.images.top": dict(image),
        "observation.images.goal": dict(image),
        "observation.environment_state": {
            "dtype": "float32",
            "shape": (ENV_STATE_DIM,),
            "names": None,
        },
        "action": {
            "dtype": "float32",
            "shape": (4,),
            "names": ["pick_x", "pick_y", "place_x", "place_y"],
        },
    }


def staging_dir(root: Path) -> Path:
    return root.with_name(root.name + ".episodes")


@dataclass
class GenerationReport:
    root: Path
    n_tasks: int
    kept: int = 0
    skipped: int = 0
    dropped: int = 0
    lost: int = 0
    frames: int = 0
    seconds: float = 0.0
    lengths: dict[str, list[int]] = field(default_factory=dict)
    already_complete: bool = False
    behaviour_policy: str | None = None
    solved: int = 0

    def summary(self) -> str:
        lines = [
            f"dataset: {self.root}",
            f"task slots: {self.n_tasks}  episodes kept: {self.kept}  draws skipped (solved at "
            f"start): {self.skipped}"
            # rollouts are kept solved or not; only the oracle's own episodes can be dropped
            + (
                ""
                if self.behaviour_policy
                else f"  draws dropped (oracle failed within 20 actions): {self.dropped}"
            )
            + (f"  slots lost: {self.lost}" if self.lost else ""),
            f"frames: {self.frames}",
        ]
        if self.behaviour_policy is not None:
            lines.insert(
                1,
                f"episodes: rollouts of {self.behaviour_policy} labelled by the oracle (DAgger); "
                f"the policy solved {self.solved} of {self.kept} within the action budget",
            )
        for obj, lens in self.lengths.items():
            if lens:
                a = np.asarray(lens)
                lines.append(
                    f"{obj}: {len(a)} episodes, actions mean {a.mean():.1f}, median {np.median(a):.0f}, "
                    f"min {a.min()}, max {a.max()}, share in 4..19: {np.mean((a >= 4) & (a <= 19)):.0%}"
                )
        if self.seconds:
            lines.append(f"generation time: {self.seconds:.0f} s")
        return "\n".join(lines)


def _check_root(root: Path, staging: Path, plan: GenerationPlan, task_range: range) -> None:
    """Refuse, before any work, a root that holds something other than this run's dataset."""
    plan_file = staging / "plan.json"
    if plan_file.exists():
        old = GenerationPlan.load(plan_file)
        if old != plan:
            raise ValueError(
                f"{staging} was generated with different settings:\n  there: {old.to_json()}\n"
                f"  asked: {plan.to_json()}\nUse another --root, or delete {root} and {staging}."
            )
    if root.exists() and any(root.iterdir()):
        sidecar = root / SIDECAR
        if not sidecar.exists():
            raise ValueError(
                f"--root {root} exists and is not a graph-transporter dataset; choose an empty or new folder."
            )
        info = json.loads(sidecar.read_text())
        if GenerationPlan.from_json(info["plan"]) != plan or info["task_range"] != [
            task_range.start,
            task_range.stop,
        ]:
            raise ValueError(
                f"--root {root} holds a dataset generated with other settings ({info['plan']}, "
                f"tasks {info['task_range']}). Use another --root or delete it."
            )


def _check_behaviour(behaviour: Behaviour) -> None:
    """Load the checkpoint here once, so a wrong path fails before any worker starts."""
    try:
        actor_for(behaviour)
    except Exception as e:  # from_pretrained raises several kinds for a bad path or repo id
        raise ValueError(
            f"--policy.path {behaviour.policy_path}: not a loadable graph_transporter checkpoint "
            f"({type(e).__name__}: {e})"
        ) from e


def _worker_init() -> None:
    import torch  # imported by LeRobot anyway; keep each worker single-threaded

    torch.set_num_threads(1)


def _run(args: tuple[TaskSpec, int, str, Behaviour | None]) -> tuple[int, str, int, bool]:
    task, max_actions, staging, behaviour = args
    result = run_task(task, max_actions, behaviour=behaviour)
    save_episode_file(Path(staging), result)
    return task.index, result.status, result.n_actions, result.solved


def _run_tasks(
    todo: list[TaskSpec], plan: GenerationPlan, staging: Path, workers: int
) -> Iterator[tuple[int, str, int, bool]]:
    jobs = [(t, plan.max_actions, str(staging), plan.behaviour()) for t in todo]
    if workers <= 1:
        for job in jobs:
            yield _run(job)
        return
    # concurrent.futures rather than multiprocessing.Pool: a worker that dies raises
    # BrokenProcessPool here instead of being silently respawned forever.
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init) as pool:
        futures = [pool.submit(_run, job) for job in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def generate(
    root: Path,
    repo_id: str,
    plan: GenerationPlan,
    workers: int = 1,
    task_range: str | None = None,
    progress: bool = True,
) -> GenerationReport:
    """Generate (or resume) the demonstrations and assemble the LeRobotDataset."""
    from tqdm.auto import tqdm

    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    root = Path(root)
    staging = staging_dir(root)
    tasks = plan.tasks()
    selected = parse_range(task_range, len(tasks))
    _check_root(root, staging, plan, selected)
    report = GenerationReport(root=root, n_tasks=len(selected))
    if _completed(root, report):
        return report
    if plan.behaviour_policy is not None:
        _check_behaviour(plan.behaviour())

    # one run at a time: a second into the same root would assemble the same dataset at once
    with hold_folder(staging, "generate"):
        if _completed(root, report):  # finished by another run while this one started
            return report
        plan.save(staging / "plan.json")
        done = finished_indices(staging)
        _note_simulation_build(staging, len(done))
        todo = [tasks[i] for i in selected if i not in done]
        start = time.perf_counter()
        actions = 0
        bar = tqdm(
            total=len(selected),
            initial=len(selected) - len(todo),
            desc="tasks",
            unit="task",
            disable=not progress,
            dynamic_ncols=True,
        )
        statuses: Counter[str] = Counter()
        solved_so_far = 0
        for _, status, n_actions, solved in _run_tasks(todo, plan, staging, workers):
            statuses[status] += 1
            solved_so_far += solved
            actions += n_actions
            bar.update(1)
            postfix = {
                "actions": actions,
                "act_per_s": f"{actions / max(time.perf_counter() - start, 1e-9):.1f}",
            }
            if plan.behaviour_policy is None:
                postfix["lost"] = statuses[STATUS_DROPPED]
            else:  # the behaviour policy's own success so far, this run's tasks only
                postfix["solved"] = f"{solved_so_far}/{statuses[STATUS_KEPT]}"
            bar.set_postfix(postfix)
        bar.close()
        _assemble(root, repo_id, plan, selected, staging, progress)
        _fill_report(report, json.loads((root / SIDECAR).read_text()))
        report.seconds = time.perf_counter() - start
        write_sequence_length_figure(root, report.lengths, rollouts=plan.behaviour_policy is not None)
    return report


def _completed(root: Path, report: GenerationReport) -> bool:
    """Whether ``root`` holds the assembled dataset already (its report then filled from it)."""
    if not (root / SIDECAR).exists():
        return False
    report.already_complete = True
    _fill_report(report, json.loads((root / SIDECAR).read_text()))
    return True


def _simulation_builds(staging: Path) -> list[str]:
    path = staging / FINGERPRINTS_FILE
    return path.read_text().split() if path.exists() else []


def _note_simulation_build(staging: Path, n_done: int) -> None:
    """Record which simulation build runs tasks here, and say so when a resumed run's build is not
    the one that ran the tasks before it: the dataset then mixes two builds' episodes (each still a
    valid demonstration, but not the episodes one build would give; docs/design.md)."""
    here = simulation_fingerprint()
    builds = _simulation_builds(staging)
    if here in builds:
        return
    if builds and n_done:
        print(
            f"warning: the {n_done} tasks already in {staging} were simulated by another build "
            f"(simulation fingerprint {', '.join(builds)}; this one {here}): the dataset will mix "
            "two builds' episodes, listed in its meta/graph_transporter.json",
            file=sys.stderr,
        )
    (staging / FINGERPRINTS_FILE).write_text("\n".join([*builds, here]) + "\n")


def _fill_report(report: GenerationReport, sidecar: dict) -> None:
    report.kept = len(sidecar["episodes"])
    report.skipped = sidecar["skipped"]
    report.dropped = sidecar["dropped"]
    report.lost = sidecar.get("lost_slots", 0)
    report.frames = sum(e["n_actions"] for e in sidecar["episodes"])
    report.solved = sum(e.get("solved", True) for e in sidecar["episodes"])
    report.behaviour_policy = sidecar["plan"].get("behaviour_policy")
    lengths: dict[str, list[int]] = {}
    for e in sidecar["episodes"]:
        lengths.setdefault(e["object"], []).append(e["n_actions"])
    report.lengths = lengths


def _assemble(
    root: Path,
    repo_id: str,
    plan: GenerationPlan,
    selected: Iterable[int],
    staging: Path,
    progress: bool,
) -> None:
    """Write the LeRobotDataset from the per-task files into a temp folder, then rename it."""
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    datasets.disable_progress_bars()  # one "Map" bar per episode would bury ours
    partial = root.with_name(root.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    if root.exists():  # an empty folder the user made
        root.rmdir()
    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=FPS,
        features=dataset_features(),
        root=partial,
        robot_type="xarm6_suction",
        use_videos=False,
        image_writer_threads=2,
        video_backend=VIDEO_BACKEND,
    )
    episodes, skipped, dropped, lost = [], 0, 0, 0
    selected = list(selected)
    for index in tqdm(selected, desc="writing LeRobotDataset", unit="ep", disable=not progress):
        path = episode_path(staging, index)
        meta = load_episode_meta(path)
        skipped += meta["skipped"]
        dropped += meta["dropped"]
        if meta["status"] == STATUS_DROPPED:
            lost += 1
            continue
        assert meta["status"] == STATUS_KEPT, meta
        data = load_episode_file(path)
        text = TASK_TEXT[meta["task"]["object"]]
        for t in range(len(data["actions"])):
            dataset.add_frame(
                {
                    "observation.images.top": data["top"][t],
                    "observation.images.goal": data["goal"],
                    "observation.environment_state": data["env_state"][t],
                    "action": data["actions"][t],
                    "task": text,
                }
            )
        dataset.save_episode()
        episodes.append(
            {
                "episode_index": len(episodes),
                "task_index": meta["task"]["index"],
                "object": meta["task"]["object"],
                "split": meta["task"]["split"],
                "seed": meta["task"]["seed"],
                "n_actions": meta["n_actions"],
                "final_distance": meta["final_distance"],
                "solved": meta.get("solved", True),
                # None for episodes staged before goal shapes were recorded (episode_goal_shapes)
                "goal_shape": meta.get("goal_shape"),
            }
        )
    dataset.finalize()
    _write_splits(partial, episodes)
    sidecar = {
        "plan": plan.to_json(),
        "task_range": [selected[0], selected[-1] + 1],
        "skipped": skipped,
        "dropped": dropped,
        "lost_slots": lost,
        "simulation_fingerprints": _simulation_builds(staging),
        "episodes": episodes,
    }
    (partial / SIDECAR).write_text(json.dumps(sidecar, indent=1))
    partial.rename(root)


def _write_splits(root: Path, episodes: list[dict]) -> None:
    """Record LeRobot's ``splits`` (``"start:end"`` episode ranges) in ``meta/info.json``.

    Episodes are written train, val, test, so each split is one contiguous range."""
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    splits = {}
    for split in ("train", "val", "test"):
        idx = [e["episode_index"] for e in episodes if e["split"] == split]
        if idx:
            assert idx == list(range(idx[0], idx[-1] + 1)), "splits must be contiguous"
            splits[split] = f"{idx[0]}:{idx[-1] + 1}"
    info["splits"] = splits
    info_path.write_text(json.dumps(info, indent=4))


def load_sidecar(root: Path) -> dict:
    path = Path(root) / SIDECAR
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: {root} is not a dataset made by `graph-transporter generate`"
        )
    sidecar = json.loads(path.read_text())
    # A dataset edited after generate (lerobot-edit-dataset writes a new folder without this file;
    # one put back by hand) would have its episodes read under other episodes' tasks and splits.
    info = Path(root) / "meta" / "info.json"
    total = json.loads(info.read_text())["total_episodes"] if info.is_file() else len(sidecar["episodes"])
    if total != len(sidecar["episodes"]):
        raise ValueError(
            f"{path} describes {len(sidecar['episodes'])} episodes but {root} holds {total}: the dataset "
            "was changed after `graph-transporter generate` (e.g. lerobot-edit-dataset); generate it "
            "again, or use `graph-transporter merge` to join datasets"
        )
    return sidecar


def _sources_bead_colors(sources: list[dict]) -> list[str]:
    """The ``bead_colors`` of the plans of a dataset's sources, each once (plans from before the
    setting existed are uniform)."""
    return sorted({source["plan"].get("bead_colors", "uniform") for source in sources})


def dataset_bead_colors(root: Path) -> str:
    """How a dataset's images render the beads (its plan's ``bead_colors``; a merge's sources
    agree, ``merge`` sees to it), so that a model is evaluated on the images it was trained on."""
    return _sidecar_bead_colors(load_sidecar(root), root)


def _sidecar_bead_colors(sidecar: dict, root: Path) -> str:
    colors = _sources_bead_colors(sidecar.get("sources", [sidecar]))
    if len(colors) != 1:
        raise ValueError(f"{root} mixes episodes of bead_colors {colors}")
    return colors[0]


def dataset_digest(root: Path) -> str:
    """What tells one dataset from another for a measurement on it: its episodes' tasks (object,
    split, seed) and how its images render the beads, not where it lies (a copy is the same)."""
    sidecar = load_sidecar(root)
    tasks = [[e["episode_index"], e["object"], e["split"], e["seed"]] for e in sidecar["episodes"]]
    colors = _sidecar_bead_colors(sidecar, root)  # the sidecar read once
    text = json.dumps({"bead_colors": colors, "episodes": tasks}, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def episode_goal_shapes(root: Path, split: str | None = None, progress: bool = False) -> dict[int, str]:
    """``{episode_index: goal shape}`` of one split (or all), for metrics per goal shape.

    Datasets generated before the sidecar recorded each episode's goal shape get it back from
    the env: reset at the episode's recorded seed with its plan's goal shapes (a merged
    dataset's: its source's) draws the same task; about 0.3 s per episode, once."""
    from tqdm.auto import tqdm

    from lerobot_graph_transporter.demonstrations.episodes import goal_shape_at

    sidecar = load_sidecar(root)
    plans = [GenerationPlan.from_json(s["plan"]) for s in sidecar.get("sources", [sidecar])]
    chosen = [e for e in sidecar["episodes"] if split is None or e["split"] == split]
    missing = [e for e in chosen if e.get("goal_shape") is None]
    out = {e["episode_index"]: e["goal_shape"] for e in chosen if e.get("goal_shape") is not None}
    for e in tqdm(missing, desc="goal shapes from the env", disable=not progress or not missing):
        plan = plans[e.get("source", 0)]
        out[e["episode_index"]] = goal_shape_at(e["object"], e["seed"], plan.shapes_for(e["object"]))
    return out


def episodes_of(root: Path, split: str | None = None, obj: str | None = None) -> list[int]:
    """Episode indices of one split and/or object (for ``--dataset.episodes``)."""
    return [
        e["episode_index"]
        for e in load_sidecar(root)["episodes"]
        if (split is None or e["split"] == split) and (obj is None or e["object"] == obj)
    ]


def write_sequence_length_figure(root: Path, lengths: dict[str, list[int]], rollouts: bool = False) -> Path:
    """The paper's Fig. 5: how many actions the oracle needed, per object (with ``rollouts``: how
    many a behaviour policy took, capped by the action budget)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.arange(0.5, 21.5, 1.0)
    labels = {"rope": "rope", "ring": "rope ring"}
    for obj, lens in lengths.items():
        ax.hist(lens, bins=bins, alpha=0.6, label=f"{labels.get(obj, obj)} (n={len(lens)})")
    ax.set_xlabel(
        "sequence length (policy actions, oracle-labelled)"
        if rollouts
        else "sequence length (oracle actions)"
    )
    ax.set_ylabel("episodes")
    ax.set_title("Distribution of sequence lengths")
    ax.legend()
    fig.tight_layout()
    png = Path(root) / "sequence_lengths.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    lines = [
        "# Sequence lengths",
        "",
        "| object | episodes | mean | median | min | max | in 4..19 |",
    ]
    lines.append("|---|---|---|---|---|---|---|")
    for obj, lens in lengths.items():
        a = np.asarray(lens)
        if len(a):
            lines.append(
                f"| {labels.get(obj, obj)} | {len(a)} | {a.mean():.1f} | {np.median(a):.0f} | "
                f"{a.min()} | {a.max()} | {np.mean((a >= 4) & (a <= 19)):.0%} |"
            )
    if rollouts:
        lines += ["", "Rollouts of a trained policy (DAgger); 20 actions = not solved within the budget."]
    else:
        lines += ["", "The paper: lengths mostly from 4 to 19 actions (its Fig. 5)."]
    (Path(root) / "sequence_lengths.md").write_text("\n".join(lines) + "\n")
    return png


def merge(shards: list[Path], root: Path, repo_id: str) -> GenerationReport:
    """Merge datasets with LeRobot's ``aggregate_datasets``, carrying our per-episode
    bookkeeping along (episodes keep the inputs' order, each remembers its ``source``).

    Inputs of one plan are shards (``--task-range`` runs) and must not overlap; inputs of
    different plans are simply combined, e.g. oracle demonstrations and DAgger rollouts
    (``generate --policy.path``) for fine-tuning on both."""
    from lerobot.datasets.aggregate import aggregate_datasets

    if len(shards) < 2:
        raise ValueError("merge needs at least two dataset folders")
    root = Path(root)
    if root.exists():
        raise ValueError(f"--root {root} exists; merge writes a new dataset")
    if len({Path(s).resolve() for s in shards}) < len(shards):
        raise ValueError(f"a dataset is listed twice: {[str(s) for s in shards]}")
    sidecars = [load_sidecar(Path(s)) for s in shards]
    # A merged input brings its own sources, so that each episode of a merge of merges still
    # knows the plan it was generated with (its goal shapes, say) and overlaps are seen inside it.
    sources: list[dict] = []
    episodes: list[dict] = []
    for shard, sidecar in zip(shards, sidecars, strict=True):
        inner = sidecar.get("sources") or [
            {"root": str(shard), "plan": sidecar["plan"], "task_range": sidecar["task_range"]}
        ]
        for e in sidecar["episodes"]:
            source = len(sources) + (e.get("source", 0) if "sources" in sidecar else 0)
            episodes.append({**e, "episode_index": len(episodes), "source": source})
        sources += inner
    colors = _sources_bead_colors(sources)
    if len(colors) > 1:
        raise ValueError(
            f"the inputs render their beads differently (bead_colors {colors}): a model trained on both "
            "would meet images of two kinds; merge datasets of one kind"
        )
    by_plan: dict[str, list[tuple[int, int]]] = {}
    for source in sources:
        by_plan.setdefault(json.dumps(source["plan"], sort_keys=True), []).append(tuple(source["task_range"]))
    for ranges in by_plan.values():
        ranges.sort()
        for (_, end), (start, _) in zip(ranges, ranges[1:], strict=False):
            if start < end:
                raise ValueError(f"shards of one plan overlap in task indices: {ranges}")
    aggregate_datasets(
        [f"local/{Path(s).name}" for s in shards],
        repo_id,
        roots=[Path(s) for s in shards],
        aggr_root=root,
    )
    ranges = sorted(tuple(s["task_range"]) for s in sources)
    merged = {
        "plan": sidecars[0]["plan"],
        "task_range": [ranges[0][0], max(end for _, end in ranges)],
        "sources": sources,
        "skipped": sum(s["skipped"] for s in sidecars),
        "dropped": sum(s["dropped"] for s in sidecars),
        "lost_slots": sum(s.get("lost_slots", 0) for s in sidecars),
        "simulation_fingerprints": list(
            dict.fromkeys(f for c in sidecars for f in c.get("simulation_fingerprints", []))
        ),
        "episodes": episodes,
    }
    (root / SIDECAR).write_text(json.dumps(merged, indent=1))
    report = GenerationReport(root=root, n_tasks=sum(len(s["episodes"]) for s in sidecars))
    _fill_report(report, merged)
    write_sequence_length_figure(root, report.lengths)
    return report
