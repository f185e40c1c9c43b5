"""Running LeRobot's own ``lerobot-train`` and ``lerobot-eval`` as subprocesses, resumably.

We drive LeRobot's tools rather than re-implementing a training loop, so what the reproduction
measures is exactly what a user gets from the documented commands.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Collection, Mapping
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

_STEP_RE = re.compile(r"step:(\S+) .*?loss:([0-9.eE+-]+)")
_METRIC_RE = re.compile(r"(\w+):([0-9.eE+-]+)")


def lerobot_executable(name: str) -> str:
    """The console script installed beside this interpreter (the venv's), else on PATH."""
    candidate = Path(sys.executable).with_name(name)
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if not found:
        raise FileNotFoundError(f"{name} not found; is lerobot installed in this environment?")
    return found


def policy_flags(fields: Mapping[str, Any]) -> list[str]:
    """``--policy.NAME=VALUE`` for lerobot's command line (draccus reads booleans as true/false)."""
    return [f"--policy.{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in fields.items()]


def _time_left(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{max(minutes, 1)} min"


@dataclass(frozen=True)
class TrainingSchedule:
    """Where a lerobot-train run starts and ends, so each echoed progress line can say its exact
    step (LeRobot prints 1.5K as "2K") and the time left at that line's pace."""

    first_step: int
    steps: int
    log_freq: int

    def note(self, k: int, line: str) -> str:
        """For the ``k``-th progress line (1-based) of this run: `` (step S of N, about T left)``.

        The first line has no time left: its pace includes the run's start-up (loading the data
        and the first steps' warm-up), which made the first estimate up to four times too long."""
        step = min((self.first_step // self.log_freq + k) * self.log_freq, self.steps)
        per_step = sum(float(m.group(1)) for m in re.finditer(r"(?:updt_s|data_s):([0-9.eE+-]+)", line))
        left = ""
        if k > 1 and per_step and step < self.steps:
            left = f", about {_time_left((self.steps - step) * per_step)} left"
        return f" (step {step} of {self.steps}{left})"


def _run_logged(
    cmd: list[str],
    log_path: Path,
    echo: bool,
    threads: int | None = None,
    label: str = "",
    schedule: TrainingSchedule | None = None,
) -> None:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("WANDB_MODE", "disabled")
    if threads is not None:  # torch's intra-op pool follows OMP_NUM_THREADS at start-up
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    prefix = f"[{label}] " if label else ""
    with open(log_path, "a") as log:
        log.write("$ " + " ".join(cmd) + "\n")
        log.flush()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        assert proc.stdout is not None
        progress_lines = 0
        for line in proc.stdout:
            log.write(line)
            # Progress lines only, from their step on: LeRobot's tracebacks of the torchcodec
            # fallback are harmless noise, and a real failure's log tail is raised below.
            if echo and "step:" in line:
                progress_lines += 1
                note = schedule.note(progress_lines, line) if schedule else ""
                print("   ", prefix + line[line.index("step:") :].rstrip() + note, flush=True)
        code = proc.wait()
    if code != 0:
        tail = "".join(log_path.read_text().splitlines(keepends=True)[-30:])
        raise RuntimeError(f"{cmd[0]} failed with exit code {code}; see {log_path}\n{tail}")


def trained_steps(train_dir: Path) -> int:
    """Step of the newest checkpoint in a lerobot-train output folder (0 if none)."""
    step_file = train_dir / "checkpoints" / "last" / "training_state" / "training_step.json"
    if not step_file.exists():
        return 0
    return int(json.loads(step_file.read_text())["step"])


def checkpoint_dir(train_dir: Path) -> Path:
    return train_dir / "checkpoints" / "last" / "pretrained_model"


def train(
    train_dir: Path,
    dataset_root: Path,
    repo_id: str,
    episodes: list[int],
    steps: int,
    batch_size: int,
    seed: int,
    policy_args: list[str],
    device: str = "cpu",
    log_freq: int = 50,
    save_freq: int | None = None,
    num_workers: int = 1,
    echo: bool = True,
    threads: int | None = None,
) -> Path:
    """Train (or resume, or skip when done) one policy with ``lerobot-train``.

    ``threads`` caps its CPU threads (default: torch's, all cores)."""
    done = trained_steps(train_dir)
    log = train_dir.with_name(train_dir.name + ".log")
    if done >= steps:
        return checkpoint_dir(train_dir)
    if done > 0:
        cfg = checkpoint_dir(train_dir) / "train_config.json"
        log_freq = int(json.loads(cfg.read_text()).get("log_freq", log_freq))  # the run's own, resumed
        cmd = [
            lerobot_executable("lerobot-train"),
            f"--config_path={cfg}",
            "--resume=true",
            f"--steps={steps}",
        ]
    else:
        if train_dir.exists():  # started but never checkpointed: start over
            shutil.rmtree(train_dir)
        cmd = [
            lerobot_executable("lerobot-train"),
            "--policy.type=graph_transporter",
            *policy_args,
            f"--policy.device={device}",
            "--policy.push_to_hub=false",
            f"--dataset.repo_id={repo_id}",
            f"--dataset.root={dataset_root}",
            "--dataset.video_backend=pyav",
            f"--dataset.episodes={json.dumps(episodes, separators=(',', ':'))}",
            f"--output_dir={train_dir}",
            f"--job_name={train_dir.name}",
            f"--steps={steps}",
            f"--batch_size={batch_size}",
            f"--seed={seed}",
            f"--log_freq={log_freq}",
            f"--save_freq={save_freq or max(steps // 4, 1)}",
            f"--num_workers={num_workers}",
            "--wandb.enable=false",
        ]
    _run_logged(cmd, log, echo, threads=threads, label=train_dir.name if threads is not None else "",
                schedule=TrainingSchedule(first_step=done, steps=steps, log_freq=log_freq))
    return checkpoint_dir(train_dir)


def side_by_side[T](
    work: Mapping[str, Callable[[int | None], T]],
    jobs: int,
    pending: Collection[str],
    what: str,
    on_done: Callable[[str], None] | None = None,
) -> dict[str, T]:
    """Call each of ``work`` (name -> function of a thread cap), ``jobs`` at a time, the CPU's
    cores shared out evenly among those ``pending`` (the others have nothing left to run and take
    no share; they are called too, to read what they made).

    Why: one small-batch torch process keeps two cores only partly busy, so on a small CPU two
    one-thread runs side by side finish before the same two one after the other (training: 21 %
    sooner on 2 cores, ``scripts/benchmark_train_jobs.py``, docs/benchmarks.md section 3). Every
    run is resumable, so a failure in one stops nothing else; the first failure is raised once all
    have ended. With one job (or one pending run) each is called in turn with no cap.
    ``on_done(name)`` is told of each run that ends without error, as it ends."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    jobs = min(jobs, len(pending))
    done = on_done or (lambda name: None)
    if jobs <= 1:
        results = {}
        for name, call in work.items():
            results[name] = call(None)
            done(name)
        return results
    threads = max(1, (os.cpu_count() or 1) // jobs)
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(call, threads): name for name, call in work.items()}
        errors: list[BaseException] = []
        for future in as_completed(futures):
            if (error := future.exception()) is not None:
                errors.append(error)
                print(f"    [{futures[future]}] {what} failed: {str(error).splitlines()[0]}", flush=True)
            else:
                done(futures[future])
    if errors:
        raise errors[0]
    return {name: future.result() for future, name in futures.items()}


def train_side_by_side(runs: Mapping[str, Mapping[str, Any]], jobs: int) -> dict[str, Path]:
    """``train`` each of ``runs`` (name -> its keyword arguments) through ``side_by_side``; runs
    already trained to their steps take no share of the cores."""
    pending = [name for name, args in runs.items() if trained_steps(args["train_dir"]) < args["steps"]]
    work = {name: partial(_train_capped, args) for name, args in runs.items()}
    return side_by_side(work, jobs, pending, "training")


def _train_capped(args: Mapping[str, Any], threads: int | None) -> Path:
    return train(**{**args, "threads": threads}) if threads is not None else train(**args)


def learning_curve(train_log: Path) -> list[dict[str, float]]:
    """Every logged step of a lerobot-train log: step, loss and our extra metrics."""
    points: list[dict[str, float]] = []
    if not train_log.exists():
        return points
    log_freq = None
    for line in train_log.read_text().splitlines():
        m = _STEP_RE.search(line)
        if not m:
            continue
        text = m.group(1)
        if text.isdigit():
            step = float(text)
            log_freq = log_freq or step
        elif points and log_freq:
            # LeRobot prints 1.5K steps as "2K": count on from the last exact step instead
            step = points[-1]["step"] + log_freq
        else:
            step = _parse_big_number(text)
        point = {"step": step}
        for key, value in _METRIC_RE.findall(line[m.start() :]):
            if key in ("step", "smpl", "ep"):
                continue
            try:
                point[key] = float(value)
            except ValueError:
                pass
        points.append(point)
    return points


def _parse_big_number(text: str) -> float:
    scale = {"K": 1e3, "M": 1e6, "B": 1e9}
    if text and text[-1] in scale:
        return float(text[:-1]) * scale[text[-1]]
    return float(text)


def evaluate(
    eval_dir: Path,
    checkpoint: Path,
    task: str,
    n_episodes: int,
    seed: int,
    batch_size: int = 1,
    device: str = "cpu",
    echo: bool = True,
    policy_overrides: dict[str, str] | None = None,
    threads: int | None = None,
) -> dict:
    """Success rate over ``n_episodes`` held-out tasks with ``lerobot-eval`` (skipped if done).

    ``policy_overrides`` are passed as ``--policy.<name>=<value>`` on top of the checkpoint's config;
    ``threads`` caps the run's CPU threads (default: torch's, all cores).
    """
    info_path = eval_dir / "eval_info.json"
    if not info_path.exists():
        if eval_dir.exists():
            shutil.rmtree(eval_dir)
        cmd = [
            lerobot_executable("lerobot-eval"),
            f"--policy.path={checkpoint}",
            f"--policy.device={device}",
            "--env.type=deformable",
            f"--env.task={task}",
            f"--eval.n_episodes={n_episodes}",
            f"--eval.batch_size={batch_size}",
            f"--seed={seed}",
            f"--output_dir={eval_dir}",
            *(f"--policy.{name}={value}" for name, value in (policy_overrides or {}).items()),
        ]
        _run_logged(cmd, eval_dir.with_name(eval_dir.name + ".log"), echo, threads=threads)
    return summarize_eval(json.loads(info_path.read_text()))


def summarize_eval(info: dict) -> dict:
    """Success and actions from lerobot-eval's ``eval_info.json``.

    The env's reward is -1 per action, so each episode's sum of rewards is minus the number of
    actions it used."""
    successes, actions = [], []
    for task_info in info.get("per_task", []):
        metrics = task_info["metrics"]
        successes.extend(bool(s) for s in metrics["successes"])
        actions.extend(-float(r) for r in metrics["sum_rewards"])
    if not successes:
        raise ValueError("eval_info.json holds no episodes")
    ok_actions = [a for a, s in zip(actions, successes, strict=True) if s]
    videos = info.get("overall", {}).get("video_paths", [])
    return {
        "n_tasks": len(successes),
        "successes": int(sum(successes)),
        "success_rate": sum(successes) / len(successes),
        "mean_actions_successful": (sum(ok_actions) / len(ok_actions)) if ok_actions else None,
        "episode_actions": actions,
        "episode_successes": successes,
        "video_paths": videos,
    }
