"""The record files a process appends to: repaired on open, whole rows
flushed per write, every write refused after one failed; and the files
written whole (the package's docstring says why)."""

from __future__ import annotations

import csv
import io
import logging
import os
import time
from pathlib import Path
from typing import Iterable

from .rows import EVENT_FIELDS, NO_NEWLINE, Event, not_whole, shortened

log = logging.getLogger(__name__)


TAIL_BYTES = 65536
"""How much of a file's end is read at a time on open (a frame of a
hundred agents' rows is about 8 KB)."""

class RecordError(Exception):
    """A record file could not be written (the OSError is the cause): the
    node stops, as it does when its log's store fails."""


class CsvLog:
    """One record file a process appends to (module docstring): repaired on
    open, whole rows flushed per call, every write refused after one failed."""

    def __init__(self, path: Path, columns: tuple[str, ...]) -> None:
        self.path = Path(path)
        self.columns = columns
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            _repair(self.path, columns)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._tail = [] if fresh else _tail_rows(self.path)
        self._failed: OSError | None = None
        self._file = open(self.path, "a", encoding="utf-8", newline="")
        self._writer = csv.writer(self._file, lineterminator="\n")  # into the file's buffer, flushed per call
        if fresh:
            self._put(self._writer.writerow, columns)

    def last_key(self) -> int | None:
        """The first column of the last complete row written before, as an int."""
        try:
            return int(self._tail[-1][0]) if self._tail else None
        except ValueError:
            return None

    def last_group(self) -> list[list[str]]:
        """The rows written before that end the file and share the last
        one's first column: in positions.csv, the last frame's rows (a frame
        a full disk cut short is finished on restart, not written again)."""
        group: list[list[str]] = []
        for row in reversed(self._tail):
            if row[0] != self._tail[-1][0]:
                break
            group.append(row)
        return group[::-1]

    def write(self, row: Iterable) -> None:
        self._put(self._writer.writerow, row)

    def write_many(self, rows: Iterable[Iterable]) -> None:
        self._put(self._writer.writerows, rows)

    def _put(self, put, what) -> None:
        """put(what) into the file's buffer and flush it -- refused after a
        failed write: what did not fit stays in the buffer, after a torn
        line on disk, so like the log's store it writes nothing more."""
        if self._failed is not None:
            raise RecordError(f"{self.path}: cannot write: refused after an earlier failure "
                              f"({self._failed.strerror or self._failed})")
        try:
            put(what)
            self._file.flush()
        except OSError as exc:
            self._failed = exc
            raise RecordError(f"{self.path}: cannot write: {exc}") from exc

    def close(self) -> None:
        """Close the file.  Never raises: a flush that fails now (the disk
        still full) loses the unwritten tail, which the next open cuts off."""
        try:
            self._file.close()
        except OSError as exc:
            log.warning("%s: closed without its unwritten tail: %s", self.path, exc)


class NumberLog(CsvLog):
    """A CsvLog whose rows hold numbers only (positions.csv): the same bytes
    the csv module writes for them -- str() of each value, and a number never
    needs quoting -- from one %-format per row.  A voter writes every agent
    each frame, and csv.writer took 4.3 ms for a hundred rows, the largest
    cost of a voter's frame at 100 agents; this takes a third of that."""

    def __init__(self, path: Path, columns: tuple[str, ...]) -> None:
        super().__init__(path, columns)
        self._format = ",".join(["%s"] * len(columns)) + "\n"

    def write_many(self, rows: Iterable[Iterable]) -> None:
        fmt = self._format
        self._put(self._file.write, "".join([fmt % (r if type(r) is tuple else tuple(r)) for r in rows]))


def _repair(path: Path, columns: tuple[str, ...]) -> None:
    """Cut a torn last line off `path` before anything is appended to it: a
    last line with no newline (the write that made it was cut short), then a
    last line that is no whole row (a torn line a restart glued a row to,
    before files were repaired).  One of each at most: a write cut short
    leaves one partial line.  Each cut is logged, with what and why."""
    with open(path, "r+b") as f:
        size = f.seek(0, 2)
        if size == 0:
            return
        f.seek(size - 1)
        end = size
        if f.read(1) != b"\n":
            end = _last_newline(f, size) + 1
            _cut(f, path, end, size, NO_NEWLINE)
        if end == 0:
            return
        start = _last_newline(f, end - 1) + 1
        if start == 0:
            return  # the header
        f.seek(start)
        line = f.read(end - 1 - start).decode("utf-8", errors="replace")
        why = not_whole(columns, next(csv.reader([line]), []))
        if why is not None:
            _cut(f, path, start, end, why)


def _cut(f, path: Path, start: int, end: int, why: str) -> None:
    f.seek(start)
    text = f.read(end - start).decode("utf-8", errors="replace").rstrip("\n")
    f.truncate(start)
    log.warning("%s: cut its torn last line %s (%d bytes; %s) before appending", path, shortened(text),
                end - start, why)


def _last_newline(f, end: int) -> int:
    """The offset of the last newline before `end` (-1: none)."""
    pos = end
    while pos > 0:
        start = max(0, pos - TAIL_BYTES)
        f.seek(start)
        at = f.read(pos - start).rfind(b"\n")
        if at >= 0:
            return start + at
        pos = start
    return -1


def _tail_rows(path: Path) -> list[list[str]]:
    """The complete rows (not the header) in a file's last TAIL_BYTES."""
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        start = max(0, size - TAIL_BYTES)
        f.seek(start)
        tail = f.read().decode("utf-8", errors="replace")
    lines = tail.split("\n")[:-1]  # whatever follows the last newline is partial (or empty)
    return [row for row in csv.reader(lines[1:]) if row]  # the first: the header, or begun before the tail


class EventLog(CsvLog):
    """events.csv: what a process saw happen, stamped with wall-clock time
    (wall_time) so that the files of several processes merge into one
    timeline, and with time_s, the seconds since the file's first row (a
    process that restarts and appends keeps counting from the same origin)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, EVENT_FIELDS)
        self.origin = _first_wall_time(self.path)

    def write(self, kind: str, frame: int | None, node: int | None, address: str, term: int | None,
              detail: str = "") -> None:
        now = time.time()
        if self.origin is None:
            self.origin = now
        super().write(Event(now, frame, kind, node, address, term, detail).row(self.origin))


def _first_wall_time(path: Path) -> float | None:
    """The wall_time of a file's first complete row (None: no row yet, or an old file without the column)."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            header, first = f.readline(), f.readline()
    except OSError:
        return None
    if not first.endswith("\n"):
        return None
    try:
        row = dict(zip(next(csv.reader([header])), next(csv.reader([first]))))
        return float(row["wall_time"])
    except (KeyError, ValueError, StopIteration):
        return None


def write_table(path: Path, columns: tuple[str, ...], rows: Iterable[Iterable]) -> None:
    """A whole CSV file (header and rows, as CsvLog writes them), replaced at once."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(rows)
    write_whole(path, buf.getvalue())


def write_whole(path: Path, text: str) -> None:
    """Whole or not at all: a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a full disk: leave no half-written stray behind
        raise


def write_whole_or_over(path: Path, text: str, short: str) -> str:
    """`write_whole`, or, when that fails -- a full disk has no room for a
    new file -- `text` written over the old file in place, into the blocks
    the disk already gave it; `short` instead if `text` would not fit in
    them.  Which it wrote: "whole", "over" or "short"; raises OSError when
    none of it could be written."""
    path = Path(path)
    try:
        write_whole(path, text)
        return "whole"
    except OSError as exc:
        failed = exc
    try:
        with open(path, "r+b") as f:
            room = max(f.seek(0, 2), os.fstat(f.fileno()).st_blocks * 512)
            body, how = (text, "over") if len(text.encode()) <= room else (short, "short")
            data = body.encode()
            if len(data) > room:
                raise failed
            f.seek(0)
            f.write(data)
            f.truncate(len(data))
            f.flush()
    except FileNotFoundError:
        raise failed from None
    return how
