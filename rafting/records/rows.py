"""The rows of a run's record files, defined once, and how they are read
back: only whole rows, a torn line listed apart (the package's docstring
says why).  Appending to the files is files.py."""

from __future__ import annotations

import csv
import io
import logging
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

log = logging.getLogger(__name__)

NO_NEWLINE = "no newline at its end: its write was cut short"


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
    # A positions.csv of a model with extra state has more columns after the usual ones.
    known = next((c for c in _WHOLE if tuple(columns[:len(c)]) == c), ())
    return len(columns), tuple((columns.index(name), name, read, what)
                               for name, (read, what) in _WHOLE.get(known, {}).items())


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


def shortened(text: str, limit: int = 60) -> str:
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
                    torn.append(TornLine(path, reader.line_num, shortened(",".join(fields)), why, whole))
                continue
            whole += 1
            yield dict(zip(columns, fields))
    if partial and torn is not None:
        torn.append(TornLine(path, text.count("\n") + 1, shortened(partial), NO_NEWLINE, whole))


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


