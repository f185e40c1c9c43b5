"""Entry point for LeRobot's plugin discovery.

LeRobot imports every installed distribution whose name starts with ``lerobot_policy_`` by that
name. Importing this module registers the ``graph_transporter`` policy and the ``deformable``
env config with LeRobot's registries (the package itself registers them only when their names
are first used, so that the command line starts without lerobot).
"""

import lerobot_graph_transporter.configuration_graph_transporter  # noqa: F401  (registers on import)
import lerobot_graph_transporter.env_config  # noqa: F401
