"""Shared fixtures: one tiny generated dataset for the whole session (generation is the slow
part, so the dataset, policy and end-to-end tests share it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

TINY_REPO_ID = "test/tiny_graph_transporter"


@pytest.fixture(scope="session")
def tiny_plan():
    from lerobot_graph_transporter.demonstrations.plan import GenerationPlan

    return GenerationPlan(tasks_per_object=3, seed=123)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, tiny_plan) -> Path:
    """3 tasks per object (1 train, 1 val, 1 test each), generated with 2 worker processes."""
    from lerobot_graph_transporter.demonstrations.generate import generate

    root = tmp_path_factory.mktemp("data") / "tiny"
    generate(root, TINY_REPO_ID, tiny_plan, workers=2, progress=False)
    return root
