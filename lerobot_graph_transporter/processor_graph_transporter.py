"""Pre/post-processing pipelines for Graph-Transporter (LeRobot's naming convention).

LeRobot's default scaffold (rename -> batch -> device -> normalise; unnormalise -> cpu) is all
this policy needs: the normalisation modes are identity (images already in [0, 1], actions in
metres), and keeping the rename and device steps is what lets ``lerobot-eval`` apply its
overrides to a saved checkpoint.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_pre_post_processors,
)

from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig


def make_graph_transporter_pre_post_processors(
    config: GraphTransporterConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
