"""Config errors that survive LeRobot's command-line parser.

draccus, which parses ``lerobot-train``'s and ``lerobot-eval``'s flags, reports a config dataclass
whose ``__post_init__`` raised as "Couldn't instantiate class X using the given arguments" and
drops the reason (``lerobot-train --policy.num_keypoints=0`` said nothing more); ``reported``
logs it to stderr before it propagates, so the user reads which value is wrong and why.

Where the config is not optional (``lerobot-eval``'s ``--env``), draccus's error is not caught
at all, and 50 lines of the parser's own traceback would follow the reason; ``reported`` puts one
line in their place, for that error only (any other uncaught error keeps its traceback).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from types import TracebackType

logger = logging.getLogger("lerobot_graph_transporter")

_last_reported: ValueError | None = None
_previous_excepthook = None


@contextmanager
def reported(config_name: str) -> Iterator[None]:
    """Log a ``ValueError`` raised inside as ``"<config_name>: <reason>"``, then re-raise it."""
    global _last_reported
    try:
        yield
    except ValueError as e:
        logger.error("%s: %s", config_name, e)
        _last_reported = e
        _install_excepthook()
        raise


def _install_excepthook() -> None:
    global _previous_excepthook
    if _previous_excepthook is None:
        _previous_excepthook = sys.excepthook
        sys.excepthook = _excepthook


def _wraps_reported(error: BaseException) -> bool:
    """True for the parser's wrapper of the last reported error (not for that error itself)."""
    cause = error.__cause__ or error.__context__
    seen = 0
    while cause is not None and seen < 16:
        if cause is _last_reported:
            return True
        cause = cause.__cause__ or cause.__context__
        seen += 1
    return False


def _excepthook(kind: type[BaseException], error: BaseException, traceback: TracebackType | None) -> None:
    if _last_reported is not None and _wraps_reported(error):
        print(f"{kind.__name__}: {error} (the reason is logged above)", file=sys.stderr)
        return
    assert _previous_excepthook is not None
    _previous_excepthook(kind, error, traceback)
