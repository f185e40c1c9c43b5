"""Config errors that survive LeRobot's command-line parser.

draccus, which parses ``lerobot-train``'s and ``lerobot-eval``'s flags, reports a config dataclass
whose ``__post_init__`` raised as "Couldn't instantiate class X using the given arguments" and
drops the reason (``lerobot-train --policy.num_keypoints=0`` said nothing more); ``reported``
logs it to stderr before it propagates, so the user reads which value is wrong and why.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

logger = logging.getLogger("lerobot_graph_transporter")


@contextmanager
def reported(config_name: str) -> Iterator[None]:
    """Log a ``ValueError`` raised inside as ``"<config_name>: <reason>"``, then re-raise it."""
    try:
        yield
    except ValueError as e:
        logger.error("%s: %s", config_name, e)
        raise
