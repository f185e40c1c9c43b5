"""Files written whole or not at all.

A reader (``compare``, a resumed run, a second ``evaluate`` setting that shares an imitation cache)
must never find half a file: ``Path.write_text`` truncates first and writes after, so a read in
between, or a kill mid-write, leaves a file that is not JSON. The text goes to a temporary file of
this process in the same folder, then ``os.replace`` puts it in place in one step (a rename within
one file system), so readers see the old file or the new one. Two writers of the same figures
(two settings measuring one cache at once) leave one of their two whole files."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_text_atomically(path: str | Path, text: str) -> None:
    """``path.write_text(text)``, seen by readers as one step; nothing left behind on failure."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
