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
import tempfile
from collections.abc import Callable, Collection, Mapping
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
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


def training_progress(schedule: TrainingSchedule | None = None) -> Callable[[str], str | None]:
    """What to echo of a lerobot-train log line: its progress lines, from their step on, with the
    ``schedule``'s note; nothing else (LeRobot's tracebacks of the torchcodec fallback are
    harmless noise, and a real failure's log tail is raised by ``_run_logged``)."""
    lines = 0

    def echo(line: str) -> str | None:
        nonlocal lines
        if "step:" not in line:
            return None
        lines += 1
        note = schedule.note(lines, line) if schedule else ""
        return line[line.index("step:") :].rstrip() + note

    return echo


_EVAL_BAR = re.compile(r"Stepping through eval batches:.*?(\d+)/(\d+) \[([0-9:]+)<([0-9:?]+)")
_RUNNING_SUCCESS = re.compile(r"running_success_rate=([0-9.]+)%")


def eval_progress(every_percent: int = 10) -> Callable[[str], str | None]:
    """What to echo of a lerobot-eval log line: its batch bar, as one line each time another
    ``every_percent`` of the batches is done. tqdm redraws the bar in place, which a log, a pipe
    or two runs side by side cannot show, so a 100-task evaluation was ten silent minutes."""
    shown, finished = 0, False

    def echo(line: str) -> str | None:
        nonlocal shown, finished
        if finished or not (bar := _EVAL_BAR.search(line)):
            return None  # tqdm draws the finished bar once more as it closes
        done, total, spent, left = int(bar[1]), int(bar[2]), bar[3], bar[4]
        reached = done * 100 // max(total, 1) // every_percent
        if done == 0 or reached <= shown and done < total:
            return None
        shown, finished = reached, done >= total
        rate = _RUNNING_SUCCESS.search(line)
        success = f", success so far {rate[1]} %" if rate else ""
        ending = f", about {left} left" if done < total else ""
        return f"lerobot-eval: batch {done} of {total}{success}, {spent} spent{ending}"

    return echo


def _run_logged(
    cmd: list[str],
    log_path: Path,
    echo: bool,
    threads: int | None = None,
    label: str = "",
    progress: Callable[[str], str | None] | None = None,
) -> None:
    """Run ``cmd`` with its output kept in ``log_path``; when ``echo``, print what ``progress``
    (default: ``training_progress()``) makes of each line, prefixed by ``label``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("WANDB_MODE", "disabled")
    if threads is not None:  # torch's intra-op pool follows OMP_NUM_THREADS at start-up
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    prefix = f"[{label}] " if label else ""
    shown = progress or training_progress()
    # LeRobot 0.6.1 leaves a tmp*.json in the temp folder at every policy-config load (see
    # GraphTransporterConfig.from_pretrained): a folder of the run's own, removed after, takes them.
    with open(log_path, "a") as log, tempfile.TemporaryDirectory(prefix="lerobot-run-") as scratch:
        env["TMPDIR"] = scratch
        log.write("$ " + " ".join(cmd) + "\n")
        log.flush()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        assert proc.stdout is not None
        for line in proc.stdout:  # text mode: tqdm's carriage returns end lines too
            log.write(line)
            if echo and (text := shown(line)) is not None:
                print("   ", prefix + text, flush=True)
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
            f"--policy.device={device}",  # this run's, not the one the interrupted run was given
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
    _run_logged(
        cmd,
        log,
        echo,
        threads=threads,
        label=train_dir.name if threads is not None else "",
        progress=training_progress(TrainingSchedule(first_step=done, steps=steps, log_freq=log_freq)),
    )
    return checkpoint_dir(train_dir)


def side_by_side[T](
    work: Mapping[str, Callable[[int | None], T]],
    jobs: int,
    pending: Collection[str],
    what: str,
    threads: int | None = None,
) -> dict[str, T]:
    """Call each of ``work`` (name -> function of a thread cap), ``jobs`` at a time, the CPU's
    cores shared out evenly among those ``pending`` (the others have nothing left to run and take
    no share; they are called too, to read what they made), or each capped to ``threads`` when
    it is given.

    Why: one small-batch torch process keeps two cores only partly busy, so on a small CPU two
    one-thread runs side by side finish before the same two one after the other (training: 21 %
    sooner on 2 cores, ``scripts/benchmark_train_jobs.py``, docs/benchmarks.md section 3). Every
    run is resumable, so a failure in one stops nothing else; the first failure is raised once all
    have ended. With one job (or one pending run) each is called in turn, with no cap unless
    ``threads`` is given."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    jobs = min(jobs, len(pending))
    if jobs <= 1:
        return {name: call(threads) for name, call in work.items()}
    threads = threads or max(1, (os.cpu_count() or 1) // jobs)
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(call, threads): name for name, call in work.items()}
        errors: list[BaseException] = []
        for future in as_completed(futures):
            if (error := future.exception()) is not None:
                errors.append(error)
                print(f"    [{futures[future]}] {what} failed: {str(error).splitlines()[0]}", flush=True)
    if errors:
        raise errors[0]
    return {name: future.result() for future, name in futures.items()}


def train_side_by_side(runs: Mapping[str, Mapping[str, Any]], jobs: int) -> dict[str, Path]:
    """``train`` each of ``runs`` (name -> its keyword arguments) through ``side_by_side``; runs
    already trained to their steps take no share of the cores."""
    pending = [name for name, args in runs.items() if trained_steps(args["train_dir"]) < args["steps"]]
    work = {name: thread_capped(train, **args) for name, args in runs.items()}
    return side_by_side(work, jobs, pending, "training")


def thread_capped[T](call: Callable[..., T], **kwargs: Any) -> Callable[[int | None], T]:
    """``call(**kwargs, threads=cap)`` as a function of the cap alone, the form ``side_by_side``
    takes; ``call``'s ``threads=None`` must mean no cap."""
    return lambda threads: call(**kwargs, threads=threads)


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
    label: str | None = None,
    env_overrides: dict[str, str] | None = None,
) -> dict:
    """Success rate over ``n_episodes`` held-out tasks with ``lerobot-eval`` (skipped if done).

    ``policy_overrides`` are passed as ``--policy.<name>=<value>`` on top of the checkpoint's config,
    ``env_overrides`` as ``--env.<name>=<value>``;
    ``threads`` caps the run's CPU threads (default: torch's, all cores); ``label`` prefixes the
    echoed progress lines (default: the folder and its parent, e.g. ``graph_transporter/rope``).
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
            *(f"--env.{name}={value}" for name, value in (env_overrides or {}).items()),
        ]
        _run_logged(
            cmd,
            eval_dir.with_name(eval_dir.name + ".log"),
            echo,
            threads=threads,
            label=label or f"{eval_dir.parent.name}/{eval_dir.name}",
            progress=eval_progress(),
        )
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
    # The last batch's spare envs (n_episodes not a multiple of the batch) are rendered too, on
    # tasks past the held-out ones: their videos are numbered after every counted episode's.
    videos = info.get("overall", {}).get("video_paths", [])[: len(successes)]
    return {
        "n_tasks": len(successes),
        "successes": int(sum(successes)),
        "success_rate": sum(successes) / len(successes),
        "mean_actions_successful": (sum(ok_actions) / len(ok_actions)) if ok_actions else None,
        "episode_actions": actions,
        "episode_successes": successes,
        "video_paths": videos,
    }
