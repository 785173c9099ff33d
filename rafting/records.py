"""The CSV files a run leaves behind: their rows, defined once, and how they
are written and read back (../DESIGN.md).

    events.csv     `Event`        time_s,wall_time,frame,type,node,address,term,detail
    applied.csv    `AppliedRow`   index,term,kind,digest
    positions.csv  `PositionRow`  frame,agent,x,y,goal_x,goal_y,error

Every file is append-only and written whole rows per `write()`, flushed at
once, so a process killed with SIGKILL -- or whose disk filled up (ENOSPC)
part-way through a write -- leaves at worst one torn last line.  A node that
restarts appends to the files it already has, so `CsvLog` repairs a file
when it opens it: a last line with no newline, or one that is not a whole
row, is cut off (and logged) before anything is appended -- else the next
row would be glued to the torn one (`150,1,s150,1,step,...`) and read back
as a different entry.  `last_key()` then tells the node where it left off,
so a re-applied frame is not written twice.  A re-applied entry is: a
restarted node writes a `restart` row (`restart_row`: the index its state
machine starts from -- its snapshot's, 0 without one -- that entry's term
and the digest of the state there), then every entry it applies again, so
that `rafting-cluster check` can see a node that applies a different entry
at an index after a restart.  A file without such a row (every file before
there were any) reads as before.  A write that fails
raises `RecordError` and the file refuses every later write, as the log's
store does (rafting/storage/errors.py).  The files a run merges from its
nodes' are written whole or not at all (`write_table`).

Readers take whole rows only: a line with the wrong number of fields, or
whose key columns do not read as numbers, is a torn line, never a row;
`read_rows(path, torn)` lists them in `torn` for whoever wants to say so
(`rafting-cluster check` does).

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
from typing import Callable, Iterable, Iterator, NamedTuple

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

    @property
    def restart(self) -> bool:
        """A restart marker (`restart_row`), not an entry: the node started
        again here, from the state at `index` whose digest is `digest`."""
        return self.kind == RESTART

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


RESTART = "restart"
"""The kind of applied.csv's restart marker (no entry's kind: those are
the swarm's command kinds and the Raft entry kinds, noop and config)."""


def restart_row(index: int, term: int, digest: str) -> tuple[int, int, str, str]:
    """applied.csv's marker row of a restart (module docstring): a whole row
    to every reader, which tells it from an entry by its kind."""
    return (index, term, RESTART, digest)


POSITION_FIELDS = PositionRow._fields
VALUE_FIELDS = POSITION_FIELDS[2:]  # x, y, goal_x, goal_y, error
APPLIED_FIELDS = tuple(f.name for f in fields(AppliedRow))
EVENT_FIELDS = ("time_s",) + tuple(f.name for f in fields(Event) if f.name != "source")


def _something(value: str) -> None:
    if not value:
        raise ValueError("blank")


_WHOLE: dict[tuple[str, ...], dict[str, tuple[Callable[[str], object], str]]] = {
    APPLIED_FIELDS: {"index": (int, "an integer"), "term": (int, "an integer"), "kind": (_something, "a word"),
                     "digest": (_something, "a digest")},
    POSITION_FIELDS: {"frame": (int, "an integer"), "agent": (int, "an integer")},
    EVENT_FIELDS: {"time_s": (float, "a number"), "wall_time": (float, "a number")},
}
"""What the key columns of a whole row of each record file hold (`not_whole`).
A glued line has more fields than a row; what else a torn line may look like
-- one field glued to a row -- is caught by these: positions.csv's five values
are not read (a voter's check reads a hundred agents' rows per frame)."""

Rules = tuple[int, tuple[tuple[int, str, Callable[[str], object], str], ...]]


def _rules(columns: tuple[str, ...]) -> Rules:
    """`_WHOLE` for a file with these columns: its field count, and (position, name, read, what) of each key."""
    return len(columns), tuple((columns.index(name), name, read, what)
                               for name, (read, what) in _WHOLE.get(tuple(columns), {}).items())


def _why_not(rules: Rules, fields: list[str]) -> str | None:
    count, keys = rules
    if len(fields) != count:
        return f"{len(fields)} field{'' if len(fields) == 1 else 's'} where a row has {count}"
    for at, name, read, what in keys:
        try:
            read(fields[at])
        except ValueError:
            return f"its {name} {fields[at]!r} is not {what}"
    return None


TAIL_BYTES = 65536
"""How much of a file's end is read at a time on open (a frame of a
hundred agents' rows is about 8 KB)."""

NO_NEWLINE = "no newline at its end: its write was cut short"


class RecordError(Exception):
    """A record file could not be written (the OSError is the cause): the
    node stops, as it does when its log's store fails."""


@dataclass(frozen=True)
class TornLine:
    """A line of a record file that is no whole row: a write cut short (a
    SIGKILL, a full disk), maybe with a later row glued to it."""

    path: Path
    line: int  # its line number in the file (the header is line 1)
    text: str  # the line as read, shortened
    why: str  # what makes it no row
    after: int  # how many whole rows come before it in the file

    def describe(self) -> str:
        return f"{self.path.name} line {self.line} ({self.text}: {self.why})"


def not_whole(columns: tuple[str, ...], fields: list[str]) -> str | None:
    """Why `fields` is no whole row of a file with these `columns` (None: it is one)."""
    return _why_not(_rules(columns), fields)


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
            self._write(columns)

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
        self._write(row)

    def write_many(self, rows: Iterable[Iterable]) -> None:
        self._refuse_after_failure()
        try:
            self._writer.writerows(rows)
            self._file.flush()
        except OSError as exc:
            raise self._write_failed(exc) from exc

    def _write(self, row: Iterable) -> None:
        self._refuse_after_failure()
        try:
            self._writer.writerow(row)
            self._file.flush()
        except OSError as exc:
            raise self._write_failed(exc) from exc

    def _refuse_after_failure(self) -> None:
        if self._failed is not None:
            raise RecordError(f"{self.path}: cannot write: refused after an earlier failure "
                              f"({self._failed.strerror or self._failed})")

    def _write_failed(self, exc: OSError) -> RecordError:
        # What did not fit stays in the file's buffer, after a torn line on
        # disk: like the log's store, write nothing more.
        self._failed = exc
        return RecordError(f"{self.path}: cannot write: {exc}")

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
        self._refuse_after_failure()
        fmt = self._format
        text = "".join([fmt % (r if type(r) is tuple else tuple(r)) for r in rows])
        try:
            self._file.write(text)
            self._file.flush()
        except OSError as exc:
            raise self._write_failed(exc) from exc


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
    log.warning("%s: cut its torn last line %s (%d bytes; %s) before appending", path, _shortened(text),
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


def _shortened(text: str, limit: int = 60) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "...")


def read_rows(path: Path, torn: list[TornLine] | None = None) -> Iterator[dict[str, str]]:
    """The whole rows of a CSV file as dicts.  A line that is no whole row
    -- a last line without its newline, one with the wrong number of fields,
    or whose key columns do not read (`not_whole`) -- is skipped, and added
    to `torn` if given."""
    path = Path(path)
    with open(path, encoding="utf-8", newline="") as f:
        text = f.read()
    partial = ""
    if text and not text.endswith("\n"):
        cut = text.rfind("\n") + 1
        text, partial = text[:cut], text[cut:]
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    whole = 0
    if header is not None:
        columns = tuple(header)
        rules = _rules(columns)
        for fields in reader:
            if not fields:
                continue  # a blank line, as csv.DictReader skips it
            why = _why_not(rules, fields)
            if why is not None:
                if torn is not None:
                    torn.append(TornLine(path, reader.line_num, _shortened(",".join(fields)), why, whole))
                continue
            whole += 1
            yield dict(zip(columns, fields))
    if partial and torn is not None:
        torn.append(TornLine(path, text.count("\n") + 1, _shortened(partial), NO_NEWLINE, whole))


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


def read_applied(path: Path, torn: list[TornLine] | None = None) -> list[AppliedRow]:
    """An applied.csv's rows with a readable index, in file order (its torn lines into `torn`)."""
    return [row for r in read_rows(path, torn) if (row := AppliedRow.parse(r)) is not None]


def read_events(path: Path, source: int | None = None, torn: list[TornLine] | None = None) -> list[Event]:
    """The complete rows of one events.csv, in file order (none if there is no
    file; rows without a readable time are skipped, with a warning; its torn
    lines into `torn`)."""
    if not Path(path).is_file():
        return []
    out = []
    for r in read_rows(path, torn):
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
