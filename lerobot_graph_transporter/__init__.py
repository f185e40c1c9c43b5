"""Graph-Transporter for LeRobot: goal-conditioned rope and rope-ring rearrangement.

The ``graph_transporter`` policy config and the ``deformable`` env config are registered with
LeRobot when their modules are imported: by LeRobot's plugin discovery (``plugin``), by any
import of the policy, and on first use of the names below. The package itself imports nothing
heavy, so that ``graph-transporter --help`` and argument checks need neither torch nor lerobot.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
    from lerobot_graph_transporter.env_config import DeformableEnvConfig

__all__ = ["DeformableEnvConfig", "GraphTransporterConfig"]
__version__ = "0.1.0"

_HOMES = {
    "GraphTransporterConfig": "lerobot_graph_transporter.configuration_graph_transporter",
    "DeformableEnvConfig": "lerobot_graph_transporter.env_config",
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_HOMES[name]), name)
