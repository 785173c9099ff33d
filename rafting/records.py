"""The CSV files a run leaves behind: their rows, defined once, and how they
are written and read back (../DESIGN.md).

    events.csv     `Event`        time_s,wall_time,frame,type,node,address,term,detail
    applied.csv    `AppliedRow`   index,term,kind,digest
    positions.csv  `PositionRow`  frame,agent,x,y,goal_x,goal_y,error

Every file is append-only and written one whole line per `write()`, flushed
at once, so a process killed with SIGKILL leaves at worst one partial last
line, which readers skip.  A node that restarts appends to the files it
already has; `last_key()` tells it where it left off, so a re-applied entry
or frame is not written twice.  The files a run merges from its nodes' are
written whole or not at all (`write_table`).

A positions.csv row read back keeps its five values as the text written:
floats are written as repr, which round-trips exactly, so two nodes' rows
compare bit for bit as text (NaN, the goal of an agent outside the
formation, included); `numbers` gives them as floats.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

log = logging.getLogger(__name__)


class PositionRow(NamedTuple):
    """One agent at one frame, as a node's integrator holds it after applying
    the frame (`Swarm.rows` gives the same columns in this order, as floats)."""

    frame: int
    agent: int
    x: str
    y: str
    goal_x: str
    goal_y: str
    error: str  # ||x - goal||; NaN for an agent outside the formation

    @property
    def values(self) -> tuple[str, str, str, str, str]:
        """x, y, goal_x, goal_y, error as written."""
        return self[2:]  # type: ignore[return-value]

    @property
    def numbers(self) -> tuple[float, ...]:
        """x, y, goal_x, goal_y, error as floats (NaN where blank or unreadable)."""
        return tuple(as_float(v, math.nan) for v in self[2:])

    def number(self, column: str) -> float:
        return as_float(getattr(self, column), math.nan)

    @classmethod
    def parse(cls, row: dict[str, str]) -> "PositionRow | None":
        """A row of read_rows; None if its frame or agent is unreadable."""
        frame, agent = as_int(row.get("frame")), as_int(row.get("agent"))
        if frame is None or agent is None:
            return None
        return cls(frame, agent, *(row.get(f) or "" for f in VALUE_FIELDS))


@dataclass(frozen=True)
class AppliedRow:
    """One committed entry a node applied: its index and term, what it was
    (init, step, input, close, config, ...) and the digest of the swarm's
    state after applying it."""

    index: int
    term: int | None
    kind: str
    digest: str

    @classmethod
    def parse(cls, row: dict[str, str]) -> "AppliedRow | None":
        """A row of read_rows; None if its index is unreadable."""
        index = as_int(row.get("index"))
        if index is None:
            return None
        return cls(index, as_int(row.get("term")), row.get("kind") or "", row.get("digest") or "")


@dataclass(frozen=True)
class Event:
    """One row of an events.csv.  Its columns are time_s (seconds since the
    file's first row -- in a run's merged events.csv, since the run's first
    row) and the fields below but `source`, the node whose file the row came
    from (None: the supervisor's); wall_time is Unix time, which orders the
    rows of several files."""

    wall_time: float
    frame: int | None
    type: str
    node: int | None
    address: str
    term: int | None
    detail: str
    source: int | None = None

    def row(self, origin: float) -> tuple:
        """The CSV row, time_s counted from `origin` (the file's first row)."""
        blank = lambda v: "" if v is None else v  # noqa: E731
        return (f"{self.wall_time - origin:.6f}", f"{self.wall_time:.6f}", blank(self.frame), self.type,
                blank(self.node), self.address, blank(self.term), self.detail)

    @classmethod
    def parse(cls, row: dict[str, str], source: int | None = None) -> "Event | None":
        """A row of read_rows; None without a readable time.  Files written
        before wall_time existed carried Unix time in time_s."""
        t = as_float(row.get("wall_time")) if "wall_time" in row else as_float(row.get("time_s"))
        if t is None:
            return None
        return cls(t, as_int(row.get("frame")), row.get("type") or "", as_int(row.get("node")),
                   row.get("address") or "", as_int(row.get("term")), row.get("detail") or "", source)


POSITION_FIELDS = PositionRow._fields
VALUE_FIELDS = POSITION_FIELDS[2:]  # x, y, goal_x, goal_y, error
APPLIED_FIELDS = tuple(f.name for f in fields(AppliedRow))
EVENT_FIELDS = ("time_s",) + tuple(f.name for f in fields(Event) if f.name != "source")


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...]) -> None:
        self.path = Path(path)
        self.columns = columns
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._last = None if fresh else _last_complete_row(self.path)
        self._file = open(self.path, "a", encoding="utf-8", newline="")
        self._writer = csv.writer(self._file, lineterminator="\n")  # into the file's buffer, flushed per call
        if fresh:
            self._write(columns)

    def last_key(self) -> int | None:
        """The first column of the last complete row written before, as an int."""
        try:
            return int(self._last[0]) if self._last else None
        except ValueError:
            return None

    def write(self, row: Iterable) -> None:
        self._write(row)

    def write_many(self, rows: Iterable[Iterable]) -> None:
        self._writer.writerows(rows)
        self._file.flush()

    def _write(self, row: Iterable) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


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
        self._file.write("".join([fmt % (r if type(r) is tuple else tuple(r)) for r in rows]))
        self._file.flush()


def _last_complete_row(path: Path) -> list[str] | None:
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 65536))
        tail = f.read().decode("utf-8", errors="replace")
    lines = tail.split("\n")
    complete = lines[:-1]  # whatever follows the last newline is partial (or empty)
    for line in reversed(complete):
        if line.strip():
            row = next(csv.reader([line]))
            return None if row[0] in ("index", "frame", "time_s") else row
    return None


def read_rows(path: Path) -> Iterator[dict[str, str]]:
    """The complete rows of a CSV file as dicts; a partial last line is skipped."""
    with open(path, encoding="utf-8", newline="") as f:
        text = f.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    yield from csv.DictReader(io.StringIO(text))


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


# --- reading back ----------------------------------------------------------------------


def read_positions(path: Path) -> Iterator[PositionRow]:
    """A positions.csv's readable rows, in file order (none if there is no file)."""
    if Path(path).is_file():
        for r in read_rows(path):
            row = PositionRow.parse(r)
            if row is not None:
                yield row


def read_applied(path: Path) -> list[AppliedRow]:
    """An applied.csv's rows with a readable index, in file order."""
    return [row for r in read_rows(path) if (row := AppliedRow.parse(r)) is not None]


def read_events(path: Path, source: int | None = None) -> list[Event]:
    """The complete rows of one events.csv, in file order (none if there is no
    file; rows without a readable time are skipped, with a warning)."""
    if not Path(path).is_file():
        return []
    out = []
    for r in read_rows(path):
        event = Event.parse(r, source)
        if event is None:
            log.warning("%s: skipping a row without a time: %r", path, r)
            continue
        out.append(event)
    return out


def as_int(value) -> int | None:
    try:
        return int(value) if value not in (None, "") else None
    except (TypeError, ValueError):
        return None


def as_float(value, default=None):
    try:
        return float(value) if value not in (None, "") else default
    except (TypeError, ValueError):
        return default


# --- whole files ---------------------------------------------------------------------------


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
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
