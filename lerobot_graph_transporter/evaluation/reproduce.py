"""``graph-transporter reproduce``: the paper's experiments end to end, resumable.

Steps (each skipped when its output exists, so an interrupted run resumes):
1. generate the demonstrations (or reuse them);
2. pretrain the keypoint detector alone (``keypoint_pretraining``), then train Graph-Transporter
   with it frozen and the no-graph baseline with ``lerobot-train`` on the train split, same
   steps, batch and seed (and the same ``train_options``, when given, beyond the paper);
3. imitation error of each on the test split and success on held-out tasks with
   ``lerobot-eval`` (``evaluation.checkpoint``); the trained Graph-Transporter once more for each
   ``inference_masks`` setting asked for (the same weights acting with fewer masks), and each of
   those rows once more per ``test_time_augmentation`` setting asked for; and each ``rows`` row,
   a trained model acting with any ``InferenceOverrides`` (the chain place and pick rules, say);
4. ``results.md`` / ``results.json`` and figures.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, replace
from pathlib import Path

from lerobot_graph_transporter.atomic_files import write_text_atomically
from lerobot_graph_transporter.demonstrations.generate import SIDECAR, episodes_of, generate
from lerobot_graph_transporter.demonstrations.plan import GenerationPlan
from lerobot_graph_transporter.evaluation import figures, lerobot_runs
from lerobot_graph_transporter.evaluation.checkpoint import (
    ENV_TASKS,
    add_success_by_shape,
    eval_done,
    held_out_success,
    imitation_errors,
    recorded_frames,
)
from lerobot_graph_transporter.evaluation.protocol import PRESETS, Preset
from lerobot_graph_transporter.evaluation.results import (
    INFERENCE_MASK_ROWS,
    TEST_TIME_AUGMENTATION_ROWS,
    add_paired_errors,
    augmented_key,
    override_key,
    override_title,
    read_notes,
    results_markdown,
    write_results,
)
from lerobot_graph_transporter.folder_lock import hold_folder
from lerobot_graph_transporter.inference_overrides import InferenceOverrides, parse_settings
from lerobot_graph_transporter.keypoint_pretraining import DetectorTraining, pretrain_detector

MODEL_CONFIG: dict[str, dict[str, bool | str]] = {
    "graph_transporter": {"use_graph": True},
    "baseline": {"use_graph": False},
    "ground_truth_keypoints": {"use_graph": True, "keypoint_source": "ground_truth"},
}
"""What sets each trained model apart: ``GraphTransporterConfig`` fields (``MODEL_ARGS`` flags)."""
MODEL_ARGS = {model: lerobot_runs.policy_flags(fields) for model, fields in MODEL_CONFIG.items()}


# Fields ``reproduce`` sets itself (what tells the models apart, the frozen pretrained detector):
# not ``train_options`` (nor are lerobot's own PreTrainedConfig fields, left out where parsed).
_SET_BY_REPRODUCE = frozenset(
    {*(k for fields in MODEL_CONFIG.values() for k in fields), "detector_path", "train_detector"}
)
TRAIN_OPTIONS_FILE = "train_options.json"
CHECKPOINT_EVERY = 500
"""Most training steps between two checkpoints, so an interrupted run loses at most this many
(about 5 to 8 minutes on 2 cores); lerobot-train always saves its last step too."""


def parse_train_options(text: str) -> dict[str, bool | int | float | str]:
    """``"name=value,name=value"`` (``--policy.`` before a name allowed) -> typed values of
    ``GraphTransporterConfig`` fields, checked by building the config of every model with them,
    e.g. ``"se2_augmentation=true"``: so the best training recipe found (docs/benchmarks.md
    section 3) is reproducible by the one command, not only the paper's."""
    import dataclasses
    import typing

    from lerobot.configs import PreTrainedConfig

    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    inherited = {f.name for f in dataclasses.fields(PreTrainedConfig)}
    hints = typing.get_type_hints(GraphTransporterConfig)
    settable = {
        f.name: hints[f.name]
        for f in dataclasses.fields(GraphTransporterConfig)
        if f.name not in inherited
        and f.name not in _SET_BY_REPRODUCE
        and f.init
        and hints[f.name] in (bool, int, float, str)
    }
    options: dict[str, bool | int | float | str] = {}
    for name, raw in parse_settings(text, skip_empty=True).items():
        if name in _SET_BY_REPRODUCE:
            raise ValueError(
                f"{name} is set by reproduce itself (it is what tells the models apart, or the "
                "pretrained detector), not a training option"
            )
        if name not in settable:
            raise ValueError(f"unknown training option {name!r} in {text!r}; choose from {sorted(settable)}")
        kind = settable[name]
        try:
            if kind is bool:
                if raw.lower() not in ("true", "false"):
                    raise ValueError(f"expected true or false, got {raw!r}")
                options[name] = raw.lower() == "true"
            else:
                options[name] = kind(raw)
        except ValueError as err:
            raise ValueError(f"training option {name}: {err}") from err
    if not options:
        raise ValueError(f"no training option in {text!r}: give name=value pairs joined by commas")
    for model, fields in MODEL_CONFIG.items():
        try:
            GraphTransporterConfig(**fields, **options, device="cpu")  # cpu: no device probe
        except ValueError as err:
            raise ValueError(f"training options {text!r} for {model}: {err}") from err
    return options


def train_option_args(options: dict[str, bool | int | float | str]) -> list[str]:
    """``lerobot-train`` flags for ``parse_train_options``' values."""
    return lerobot_runs.policy_flags(options)


def check_train_options(output_dir: Path, options: dict, models: tuple[str, ...]) -> None:
    """Refuse to resume an output folder whose models were trained with other options: its
    checkpoints would be reused (or continued) under a command that no longer says how they
    were made. A folder from before this file existed was trained with none."""
    path = output_dir / TRAIN_OPTIONS_FILE
    if path.exists():
        before = json.loads(path.read_text())
    elif any(lerobot_runs.trained_steps(output_dir / "train" / m) > 0 for m in models):
        before = {}
    else:
        before = options
    if before != options:
        raise ValueError(
            f"{output_dir} holds models trained with training options {before or 'none'}; this run asks "
            f"for {options or 'none'}. Give another --output-dir (the dataset can be copied or linked "
            "there to reuse it) or the same options"
        )
    path.write_text(json.dumps(options, indent=2))


def check_rows(rows: tuple[tuple[str, InferenceOverrides], ...], models: tuple[str, ...]) -> None:
    """Fail before anything is trained if a ``rows`` row names a model not trained, gives no
    setting, or asks its model for something it cannot do (masks the baseline lacks)."""
    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig

    for model, overrides in rows:
        if model not in models:
            raise ValueError(
                f"row {model}:{overrides.describe()} re-evaluates {model}, which is not trained "
                f"in this run (trained: {', '.join(models)})"
            )
        if not overrides.given():
            raise ValueError(f"row for {model} gives no setting: it would repeat the {model} row")
        try:
            overrides.apply(GraphTransporterConfig(**MODEL_CONFIG[model], device="cpu"))  # no device probe
        except ValueError as err:
            raise ValueError(f"row {model}:{overrides.describe()}: {err}") from err


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def _machine() -> str:
    """The machine and the simulation build: per-task episodes differ between builds."""
    import os
    from importlib.metadata import version

    import numpy as np
    import torch
    from gym_deformable.fingerprint import simulation_fingerprint

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    cpu = platform.processor() or platform.machine()
    return (
        f"{cpu}, {os.cpu_count()} cores, {gpu}, torch {torch.__version__}, pybullet {version('pybullet')}, "
        f"numpy {np.__version__}, simulation fingerprint {simulation_fingerprint()}"
    )


class StageTimes:
    """Seconds spent in each stage, kept in ``timings.json`` so a resumed run still reports the
    whole time spent (each stage counts where it actually ran)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seconds: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}
        self._lock = threading.Lock()

    def add(self, stage: str, seconds: float) -> None:
        with self._lock:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds
            self._write()

    @contextmanager
    def timing(self, stage: str, every: float = 30.0, work_left: bool = True) -> Iterator[None]:
        """Counts the block's wall time to ``stage``, written every ``every`` seconds while it runs
        and once more as it ends (error or not): a run killed mid-stage (a lost session, a
        reboot) keeps all but the last ``every`` seconds, where one written at the end kept
        nothing of its interrupted parts (half of a 214-minute training, twenty-fourth session).
        Runs side by side within the block count once: it is the stage's wall time. With
        ``work_left=False`` (the stage's outputs are there already, the block only reads them)
        nothing is counted."""
        if not work_left:
            yield
            return
        mark = time.perf_counter()

        def record() -> None:  # the ticker's, then (once it has stopped) the block's end
            nonlocal mark
            now = time.perf_counter()
            self.add(stage, now - mark)
            mark = now

        stop = threading.Event()

        def tick() -> None:
            while not stop.wait(every):
                record()

        ticker = threading.Thread(target=tick, name=f"timing {stage}", daemon=True)
        ticker.start()
        try:
            yield
        finally:
            stop.set()
            ticker.join()
            record()

    def _write(self) -> None:
        # Whole or not at all: a kill mid-write must not leave a file the resumed run cannot read.
        write_text_atomically(self.path, json.dumps(self.seconds, indent=2))

    def summary(self) -> str:
        total = sum(self.seconds.values())
        parts = ", ".join(f"{k} {v / 60:.1f} min" for k, v in self.seconds.items())
        return f"{total / 60:.1f} min in all ({parts})"


def reproduce(output_dir: Path, *args, **kwargs) -> dict:
    """The whole experiment into ``output_dir``, one run at a time there (``folder_lock``): a second
    run into the same folder would train the same checkpoints at once. Arguments: ``_reproduce``'s."""
    with hold_folder(Path(output_dir), "reproduce"):
        return _reproduce(output_dir, *args, **kwargs)


def _reproduce(
    output_dir: Path,
    preset: Preset,
    preset_name: str,
    results_dir: Path,
    device: str = "cpu",
    models: tuple[str, ...] = ("graph_transporter", "baseline"),
    progress: bool = True,
    inference_mask_rows: tuple[str, ...] = (),
    test_time_augmentation_rows: tuple[str, ...] = (),
    rows: tuple[tuple[str, InferenceOverrides], ...] = (),
    train_options: dict[str, bool | int | float | str] | None = None,
) -> dict:
    unknown = [s for s in inference_mask_rows if s not in INFERENCE_MASK_ROWS]
    if unknown:
        raise ValueError(f"unknown inference_masks rows {unknown}; choose from {sorted(INFERENCE_MASK_ROWS)}")
    unknown = [s for s in test_time_augmentation_rows if s not in TEST_TIME_AUGMENTATION_ROWS]
    if unknown:
        raise ValueError(
            f"unknown test_time_augmentation rows {unknown}; "
            f"choose from {sorted(TEST_TIME_AUGMENTATION_ROWS)}"
        )
    if inference_mask_rows and "graph_transporter" not in models:
        raise ValueError("inference_masks rows re-evaluate the trained Graph-Transporter: train it too")
    check_rows(rows, models)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    train_options = dict(train_options or {})
    check_train_options(output_dir, train_options, models)
    (output_dir / "preset.json").write_text(json.dumps({preset_name: asdict(preset)}, indent=2))
    root = output_dir / "dataset"
    repo_id = f"local/graph_transporter_{preset_name}"

    # Read before anything is written: the figures and results below are tracked files, and
    # writing them first would mark every run "-dirty".
    commit = _git_commit()
    times = StageTimes(output_dir / "timings.json")
    print(f"[1/4] demonstrations: {preset.tasks_per_object} tasks per object -> {root}", flush=True)
    plan = GenerationPlan(tasks_per_object=preset.tasks_per_object, seed=preset.seed)
    with times.timing("generate", work_left=not (root / SIDECAR).exists()):
        report = generate(root, repo_id, plan, workers=preset.workers, progress=progress)
    print(report.summary(), flush=True)
    train_episodes = episodes_of(root, "train")

    ours: dict = {}
    checkpoints: dict[str, Path] = {}
    model_args = {m: [*MODEL_ARGS[m], *train_option_args(train_options)] for m in models}
    detector_report = None
    if "graph_transporter" in models:
        print(f"[2/4] keypoint detector: {preset.detector_steps} steps alone", flush=True)
        detector_file = output_dir / "detector" / "detector.safetensors"
        with times.timing("pretrain detector", work_left=not detector_file.exists()):
            detector_report = pretrain_detector(
                root,
                repo_id,
                detector_file,
                DetectorTraining(steps=preset.detector_steps, seed=preset.seed),
                progress=progress,
                device=device,
            )
        model_args["graph_transporter"] += detector_report["policy_flags"]
    together = f", {min(preset.train_jobs, len(models))} at a time" if preset.train_jobs > 1 else ""
    print(
        f"[2/4] training {', '.join(models)}: {preset.steps} steps, batch {preset.batch_size}{together}",
        flush=True,
    )
    pending = [m for m in models if lerobot_runs.trained_steps(output_dir / "train" / m) < preset.steps]
    runs = {
        model: dict(
            train_dir=output_dir / "train" / model,
            dataset_root=root,
            repo_id=repo_id,
            episodes=train_episodes,
            steps=preset.steps,
            batch_size=preset.batch_size,
            seed=preset.seed,
            policy_args=model_args[model],
            device=device,
            log_freq=max(preset.steps // 30, 1),
            save_freq=min(max(preset.steps // 4, 1), CHECKPOINT_EVERY),
            echo=progress,
        )
        for model in models
    }
    with times.timing(f"train {' + '.join(pending)}", work_left=bool(pending)):
        checkpoints.update(lerobot_runs.train_side_by_side(runs, jobs=preset.train_jobs))
    # (results key, checkpoint, overrides, stage label): every trained model as trained, the
    # Graph-Transporter once per extra mask setting, then each of those rows once per test-time
    # augmentation, then the ``rows`` rows as given, each kept under its own key and folders; the
    # label keeps the added rows' time apart from the paper's rows' in timings.json.
    evaluations = [(m, checkpoints[m], InferenceOverrides(), "") for m in models]
    graph = checkpoints.get("graph_transporter")
    evaluations += [
        (INFERENCE_MASK_ROWS[s], graph, InferenceOverrides(inference_masks=s), "")
        for s in inference_mask_rows
    ]
    evaluations += [
        (
            augmented_key(key, tta),
            checkpoint,
            replace(overrides, test_time_augmentation=tta),
            ", test-time augmentation rows",
        )
        for key, checkpoint, overrides, _ in list(evaluations)
        for tta in test_time_augmentation_rows
    ]
    row_titles = {}
    for model, overrides in rows:
        key = override_key(model, overrides)
        if key not in row_titles:
            row_titles[key] = override_title(model, overrides)
            evaluations.append((key, checkpoints[model], overrides, ", --rows rows"))
    # The imitation errors run in this process, one row at a time; then every row's lerobot-eval
    # runs ``eval_jobs`` at a time (one object of one row each), a stage at a time so that each
    # stage's recorded time is its wall time.
    for key, checkpoint, overrides, stage in evaluations:
        setting = f" with {overrides.describe()}" if overrides.given() else ""
        print(f"[3/4] {key}: imitation error on the test split{setting}", flush=True)
        cache = output_dir / "imitation" / f"{key}.json"
        with times.timing("imitation" + stage, work_left=not cache.exists()):
            errors = imitation_errors(
                checkpoint,
                root,
                repo_id,
                cache,
                device=device,
                progress=progress,
                overrides=overrides,
                frames=True,
            )
        ours[key] = {obj: dict(values) for obj, values in errors.items()}
    # Table I's claim, tested: every row's errors minus Graph-Transporter's, frame by frame.
    add_paired_errors(
        ours, {key: recorded_frames(output_dir / "imitation" / f"{key}.json") for key, *_ in evaluations}
    )
    for stage in dict.fromkeys(stage for *_, stage in evaluations):
        work = {
            f"{key}/{obj}": lerobot_runs.thread_capped(
                held_out_success,
                checkpoint=checkpoint,
                obj=obj,
                out=output_dir / "eval" / key / obj,
                eval_episodes=preset.eval_episodes,
                seed=preset.eval_seed,
                eval_batch_size=preset.eval_batch_size,
                device=device,
                progress=progress,
                overrides=overrides,
            )
            for key, checkpoint, overrides, row_stage in evaluations
            if row_stage == stage
            for obj in ENV_TASKS
        }
        pending = [name for name in work if not eval_done(output_dir / "eval" / name)]
        if pending:
            together = f", {min(preset.eval_jobs, len(pending))} at a time" if preset.eval_jobs > 1 else ""
            print(
                f"[3/4] lerobot-eval on {preset.eval_episodes} held-out tasks per object: "
                f"{len(pending)} runs{together} ({', '.join(pending)})",
                flush=True,
            )
        with times.timing("lerobot-eval" + stage, work_left=bool(pending)):
            measured = lerobot_runs.side_by_side(work, preset.eval_jobs, pending, "lerobot-eval")
        for name, summary in measured.items():
            key, obj = name.split("/")
            ours[key].setdefault(obj, {}).update(summary)
    # Which goal shapes each row fails: the tasks' shapes, drawn once here (every row shares them).
    for key, *_ in evaluations:
        for obj in ENV_TASKS:
            ours[key][obj] = add_success_by_shape(
                obj, output_dir / "eval" / key / obj, ours[key][obj], seed=preset.eval_seed, progress=progress
            )

    print("[4/4] results and figures", flush=True)
    figure_dir = results_dir / "figures"
    figure_paths = figures.make_all(
        output_dir, root, repo_id, checkpoints, ours, figure_dir, device, titles=row_titles
    )
    context = {
        "command": " ".join(["graph-transporter", *sys.argv[1:]])
        if sys.argv
        else "graph-transporter reproduce",
        "commit": commit,
        "machine": _machine(),
        "preset": preset_name,
        "steps": preset.steps,
        "batch_size": preset.batch_size,
        "train_options": train_options,
        "wall_time": times.summary(),
        "detector": ({"steps": preset.detector_steps, **detector_report["val"]} if detector_report else None),
        "figures": [str(p.relative_to(results_dir)) for p in figure_paths],
        "row_titles": row_titles,
    }
    notes = read_notes(results_dir)  # hand-written analysis of the run, kept across regenerations
    if notes:
        context["notes"] = notes
    write_results(ours, context, results_dir)
    print(results_markdown(ours, context))
    return ours


def preset_with_overrides(name: str, **overrides: int | None) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    values = {k: v for k, v in overrides.items() if v is not None}
    for key, value in values.items():
        if isinstance(value, int) and value < 1 and key != "seed":
            raise ValueError(f"--{key.replace('_', '-')} must be >= 1, got {value}")
    return replace(PRESETS[name], **values)
