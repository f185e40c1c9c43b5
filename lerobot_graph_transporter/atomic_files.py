"""Files written whole or not at all.

A reader (``compare``, a resumed run, a second ``evaluate`` setting that shares an imitation cache)
must never find half a file: ``Path.write_text`` truncates first and writes after, so a read in
between, or a kill mid-write, leaves a file that is not JSON. The text goes to a temporary file of
this process and thread in the same folder, then ``os.replace`` puts it in place in one step (a
rename within one file system), so readers see the old file or the new one. Two writers of the
same figures (two settings measuring one cache at once) leave one of their two whole files."""

from __future__ import annotations

import os
import threading
from pathlib import Path


def write_text_atomically(path: str | Path, text: str) -> None:
    """``path.write_text(text)``, seen by readers as one step; nothing left behind on failure.
    The file gets the permissions ``write_text`` would give it (the umask's, unlike ``mkstemp``'s
    owner-only ones): results and caches are read by others too."""
    path = Path(path)
    partial = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.partial")
    try:
        with open(partial, "w") as f:
            f.write(text)
        os.replace(partial, path)
    except BaseException as e:
        partial.unlink(missing_ok=True)
        if isinstance(e, OSError):  # named by the file asked for, not the partial one never seen
            raise type(e)(e.errno, e.strerror, str(path)) from e
        raise
