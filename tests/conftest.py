"""Shared fixtures: one tiny generated dataset for the whole session (generation is the slow
part, so the dataset, policy and end-to-end tests share it)."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

TINY_REPO_ID = "test/tiny_graph_transporter"


def pytest_configure(config) -> None:
    """Under pytest-xdist (the README's test command runs one worker per logical core, up to 4)
    each worker gets its share of the cores: torch's default of every core per worker would
    oversubscribe them, and a tiny net's step then takes several times as long."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import torch

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


def pytest_collection_modifyitems(items) -> None:
    """``slow``: the end-to-end module (``lerobot-train`` and ``lerobot-eval`` subprocesses) and
    every test that needs the tiny checkpoint, which a ``lerobot-train`` subprocess builds, so
    that ``-m "not slow"`` is a quick loop over the rest."""
    for item in items:
        if item.path.name == "test_end_to_end.py" or "trained" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


def built_once(tmp_path_factory, name: str, build: Callable[[Path], None]) -> Path:
    """A session fixture's folder, built by one pytest-xdist worker for all of them (each would
    otherwise generate and train its own): the first to come builds it under a lock in the folder
    the workers share, the others wait and reuse it. Without xdist, a folder of this session."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        folder = tmp_path_factory.mktemp(name)
        build(folder)
        return folder
    shared = tmp_path_factory.getbasetemp().parent
    folder, done = shared / name, shared / f"{name}.done"
    with open(shared / f"{name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)  # what a worker that failed half-way left
            folder.mkdir()
            build(folder)
            done.touch()
    return folder


@pytest.fixture(scope="session", autouse=True)
def scratch_in_the_session_folder(tmp_path_factory):
    """What the tests and their subprocesses (lerobot-train, lerobot-eval) put in the temp folder
    and in datasets' Arrow cache stays in this session's folder, which pytest prunes. Before, a
    day of test runs here left a thousand ``tmp*.json`` in /tmp (LeRobot's config loader) and 750
    Arrow caches, 112 MB, in ~/.cache/huggingface/datasets (one per dataset folder loaded)."""
    import tempfile

    import datasets

    temp, arrow = tmp_path_factory.mktemp("temp"), tmp_path_factory.mktemp("arrow")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tempfile, "tempdir", str(temp))
        patch.setattr(datasets.config, "HF_DATASETS_CACHE", arrow)
        patch.setenv("TMPDIR", str(temp))
        patch.setenv("HF_DATASETS_CACHE", str(arrow))
        yield


@pytest.fixture
def one_thread():
    """Tiny nets gain nothing from threads, and spinning threads crawl on a shared CPU."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_plan():
    from lerobot_graph_transporter.demonstrations.plan import GenerationPlan

    return GenerationPlan(tasks_per_object=3, seed=123)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, tiny_plan) -> Path:
    """3 tasks per object (1 train, 1 val, 1 test each), generated with 2 worker processes."""
    from lerobot_graph_transporter.demonstrations.generate import generate

    def build(folder: Path) -> None:
        generate(folder / "tiny", TINY_REPO_ID, tiny_plan, workers=2, progress=False)

    return built_once(tmp_path_factory, "data", build) / "tiny"


BIN = Path(sys.executable).parent
CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SMALL = [
    "--policy.fcn_width=8",
    "--policy.detector_width=8",
    "--policy.crop_size=16",
    "--policy.gcn_hidden=16",
]


SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    """``scripts/<name>.py`` as a module: the scripts are not a package, their functions are tested."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def subprocess_env(**extra: str) -> dict:
    env = dict(os.environ)
    env.update(HF_HUB_OFFLINE="1", WANDB_MODE="disabled", OMP_NUM_THREADS="1", **extra)
    return env


def run_tool(cmd: list[str], *, succeed: bool = True, **env: str) -> subprocess.CompletedProcess:
    """A LeRobot or project command as a subprocess (offline, one thread, ``env`` on top); unless
    told otherwise, its failure fails the test with the end of its output."""
    run = subprocess.run(cmd, capture_output=True, text=True, env=subprocess_env(**env), timeout=600)
    if succeed:
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return run


@pytest.fixture(scope="session")
def trained(tiny_dataset, tmp_path_factory) -> Path:
    """A 3-step lerobot-train run on the tiny dataset's train split (tiny network widths)."""
    from lerobot_graph_transporter.demonstrations.generate import episodes_of

    def build(folder: Path) -> None:
        out = folder / "run"
        # The ready config of configs/, with the data and sizes of this test on top.
        cmd = [
            str(BIN / "lerobot-train"),
            f"--config_path={CONFIGS / 'graph_transporter.json'}",
            *SMALL,
            f"--dataset.repo_id={TINY_REPO_ID}",
            f"--dataset.root={tiny_dataset}",
            f"--dataset.episodes={json.dumps(episodes_of(tiny_dataset, 'train'))}",
            f"--output_dir={out}",
            "--steps=3",
            "--batch_size=2",
            "--num_workers=0",
            "--log_freq=1",
            "--save_freq=3",
            "--seed=1",
            "--wandb.enable=false",
        ]
        run = run_tool(cmd)
        (out.parent / "train.log").write_text(run.stdout + run.stderr)

    return built_once(tmp_path_factory, "train", build) / "run"
