"""Graph-Transporter for LeRobot: goal-conditioned rope and rope-ring rearrangement.

Importing the package registers the ``graph_transporter`` policy config and the ``deformable``
env config with LeRobot (the policy and processor modules are found by LeRobot's naming
convention from the config's module path).
"""

from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
from lerobot_graph_transporter.env_config import DeformableEnvConfig

__all__ = ["DeformableEnvConfig", "GraphTransporterConfig"]
__version__ = "0.1.0"
