"""Entry point for LeRobot's plugin discovery.

LeRobot imports every installed distribution whose name starts with ``lerobot_policy_`` by that
name. Importing this module registers the ``graph_transporter`` policy and the ``deformable``
env config with LeRobot's registries.
"""

import lerobot_graph_transporter  # noqa: F401  (registration happens on import)
