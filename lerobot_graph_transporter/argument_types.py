"""argparse types that refuse, while parsing, what a command would otherwise fail on only after its
slow work: an output path it cannot write (``imitation --output`` measured the whole split first,
``export-detector`` loaded the model), and a device name torch does not know.

Pure path and string checks, no torch import: ``--help`` stays instant. Whether a known device is
present is the command's to check (``check_device``), as that needs torch."""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable
from pathlib import Path

_DEVICE = re.compile(r"cpu|mps|xpu|cuda(:\d+)?")


def _creatable(path: Path, what: str) -> None:
    """``path`` can be made or replaced: its nearest existing ancestor (its folder, or the folder
    above those still to be made) is a folder this user may write in."""
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise argparse.ArgumentTypeError(f"cannot create {what} {path}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot create {what} {path}: {ancestor} is not writable")


def output_folder(text: str) -> Path:
    """A folder the command writes into: an existing folder, or one that can be created."""
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file; give a folder")
    if not path.exists():
        _creatable(path, "folder")
    elif not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"folder {path} is not writable")
    return path


def new_folder(text: str) -> Path:
    """A folder the command makes, refusing one that exists (``merge`` writes a new dataset)."""
    path = Path(text).expanduser()
    if path.exists():
        raise argparse.ArgumentTypeError(f"{path} exists; give a new folder")
    _creatable(path, "folder")
    return path


def output_file(suffix: str | None = None) -> Callable[[str], Path]:
    """A file the command writes (its folder made if missing), ending in ``suffix`` when given."""

    def parse(text: str) -> Path:
        path = Path(text).expanduser()
        if suffix is not None and path.suffix != suffix:
            raise argparse.ArgumentTypeError(f"{path} must end in {suffix}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{path} is a folder; give a file name")
        _creatable(path, "file")
        return path

    return parse


def _number(convert: Callable[[str], float], kind: str, ok: Callable[[float], bool], need: str):
    """An argparse type converting with ``convert``, refusing, while parsing, what ``ok`` rejects."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from err
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{need}, got {value}")
        return value

    return parse


positive_int: Callable[[str], int] = _number(int, "an integer", lambda v: v >= 1, "must be >= 1")
"""A count, refused before any work starts when it is not >= 1."""
positive_float: Callable[[str], float] = _number(float, "a number", lambda v: v > 0, "must be > 0")
"""A rate or a width, refused while parsing when it is not > 0 (nan included)."""


def device_name(text: str) -> str:
    """cpu, cuda, cuda:N, mps or xpu (the names LeRobot's ``get_safe_torch_device`` takes)."""
    if not _DEVICE.fullmatch(text):
        raise argparse.ArgumentTypeError(f"unknown device {text!r}: use cpu, cuda, cuda:N, mps or xpu")
    return text


def check_device(name: str) -> None:
    """A clear error, before any loading, when the device is not on this machine."""
    from lerobot.utils.device_utils import get_safe_torch_device

    get_safe_torch_device(name)  # ValueError: "Requested device 'cuda' but CUDA is not available."
