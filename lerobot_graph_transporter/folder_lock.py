"""One run at a time per output folder.

``generate`` and ``reproduce`` resume from what an earlier run left in their folder, so a second
run started into the same folder while the first still works (a resume typed in another terminal)
would write the same files at once: two trainings into one checkpoint folder, two assemblies of
one dataset. The second run stops at once instead, naming the first; ``evaluate`` holds one lock
per measurement (its settings keep files of their own, so two settings may share a folder). The
lock is ``flock`` on a file in the folder: the system drops it when its holder exits, however it
ends (Ctrl-C, a kill), so an interrupted run never leaves a stale lock behind for the resume to
trip over. A holder that ends normally also removes the file (and a folder it made that is still
empty); the next one to lock checks that it locked the file that is there, not the one removed."""

from __future__ import annotations

import fcntl
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import IO

LOCK_FILE = ".graph_transporter.lock"


class FolderInUse(ValueError):
    """Another run holds the folder (a ValueError, so the command line prints it as an error)."""


@contextmanager
def hold_folder(
    folder: Path, command: str, lock_file: str = LOCK_FILE, wait_for: str | None = None
) -> Iterator[None]:
    """Hold ``folder`` (created if missing) for this process while the block runs; another
    ``lock_file`` holds one measurement of a folder that keeps several (``evaluate``'s settings).
    Given ``wait_for`` (what the holder makes), a held lock is waited for, saying so, instead of
    refused: for work two runs may need at once that the first does for both, such as the
    imitation cache two ``evaluate`` settings differing in goal shapes alone share (the second
    then reads it). A file system without ``flock`` support is used unlocked, as before this lock
    existed."""
    folder = Path(folder)
    path = folder / lock_file
    handle, locked, made = _acquire(path, folder, wait_for)
    try:
        if locked:
            handle.seek(0)
            handle.truncate()
            handle.write(f"graph-transporter {command} (pid {os.getpid()})\n")
            handle.flush()
        yield
    finally:
        # The lock file goes while still held (a waiter then finds it unlinked and takes a new
        # one, `_acquire`), and so does a folder this hold made that nothing else was written in:
        # a run refused after its first step (a bad flag) leaves nothing behind.
        with suppress(OSError):
            path.unlink()
            if made:
                folder.rmdir()  # only when empty
        handle.close()  # releases the lock


def _acquire(path: Path, folder: Path, wait_for: str | None) -> tuple[IO[str], bool, bool]:
    """The open lock file; whether it is locked (False: no flock on this file system), retried
    while the file locked was unlinked by the holder that released it; whether the folder was
    made here."""
    made = False
    while True:
        if not folder.exists():
            folder.mkdir(parents=True, exist_ok=True)
            made = True
        try:
            handle = open(path, "a+")  # held open for the whole block
        except FileNotFoundError:  # the folder, just removed by a holder that ended: make it again
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            if wait_for is None:
                handle.close()
                raise FolderInUse(
                    f"{folder} is in use by {holder}: wait for it to end (it resumes from the same "
                    "folder, so nothing is gained by a second run) or stop it, or give another folder"
                ) from None
            print(f"waiting for another run making {wait_for} ({holder})", file=sys.stderr, flush=True)
            fcntl.flock(handle, fcntl.LOCK_EX)
        except OSError:
            return handle, False, made  # no flock here (some network file systems): unlocked
        try:
            if os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino:
                return handle, True, made
        except FileNotFoundError:
            pass
        handle.close()  # the released holder's file, unlinked: lock the one at the path now
