"""Small files replaced whole: write a temp file, fsync it, rename it over
the old one, fsync the directory.

rename(2) within one directory is atomic, so after a crash the name points at
either the old contents or the new, never a mixture; the fsync before the
rename makes sure the new contents are on disk before the name can point at
them, and the fsync of the directory makes the rename itself durable.  A
crash before the rename leaves the temp file behind; it was never promised to
anyone, so recovery simply removes it.  The file is a magic tag followed by
one framed record (`framing`), and must end exactly there.

The helpers here take a `durable` flag: with the "never" fsync policy the
same steps run without the fsyncs (atomic against a process crash, not
against a power cut).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from .errors import CorruptStateError
from .framing import Outcome, frame, read_frame

log = logging.getLogger(__name__)

TEMP_SUFFIX = ".tmp"


def fsync_dir(directory: Path) -> None:
    """Make the names in `directory` (created, renamed, removed) durable."""
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_all(fd: int, data: bytes | memoryview, offset: int) -> None:
    """pwrite until done: a short write is legal and must not lose the rest."""
    view = memoryview(data)
    while view:
        written = os.pwrite(fd, view, offset)
        view = view[written:]
        offset += written


def temp_path(path: Path) -> Path:
    return path.with_name(path.name + TEMP_SUFFIX)


def remove_leftover_temp(path: Path) -> None:
    """A temp file means an atomic write was interrupted before its rename;
    the old file (or none) is still the truth."""
    temp = temp_path(path)
    if temp.exists():
        log.warning("%s: removing leftover temp file of an interrupted write", temp)
        temp.unlink()


def store(path: Path, magic: bytes, payload: bytes, *, durable: bool) -> None:
    temp = temp_path(path)
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        write_all(fd, magic + frame(payload), 0)
        if durable:
            os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(temp, path)
    if durable:
        fsync_dir(path.parent)


def load(path: Path, magic: bytes) -> memoryview | None:
    """The payload stored at `path`, or None if there is no such file."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    if not data.startswith(magic):
        raise CorruptStateError(path, f"does not start with the magic tag {magic!r}")
    outcome, payload, end = read_frame(data, len(magic))
    if outcome is not Outcome.OK:
        # The file was renamed into place only after it was complete, so no
        # damage here can be a torn write.
        raise CorruptStateError(path, outcome.value)
    if end != len(data):
        raise CorruptStateError(path, f"{len(data) - end} unexpected bytes after the record")
    assert payload is not None
    return payload
