"""The CSV files a run leaves behind, and their columns (../DESIGN.md).

Every file is append-only and written one whole line per `write()`, flushed
at once, so a process killed with SIGKILL leaves at worst one partial last
line, which readers skip.  A node that restarts appends to the files it
already has; `last_key()` tells it where it left off, so a re-applied entry
or frame is not written twice.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Iterable, Iterator

EVENT_FIELDS = ("time_s", "wall_time", "frame", "type", "node", "address", "term", "detail")
"""time_s: seconds since the file's first row (in a run's merged events.csv, since
the run's first row); wall_time: Unix time, which orders the rows of several files."""
APPLIED_FIELDS = ("index", "term", "kind", "digest")
POSITION_FIELDS = ("frame", "agent", "x", "y", "goal_x", "goal_y", "error")


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...]) -> None:
        self.path = Path(path)
        self.columns = columns
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._last = None if fresh else _last_complete_row(self.path)
        self._file = open(self.path, "a", encoding="utf-8", newline="")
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
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerows(rows)
        self._file.write(buf.getvalue())
        self._file.flush()

    def _write(self, row: Iterable) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(row)
        self._file.write(buf.getvalue())
        self._file.flush()

    def close(self) -> None:
        self._file.close()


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
        super().write((f"{now - self.origin:.6f}", f"{now:.6f}", "" if frame is None else frame, kind,
                       "" if node is None else node, address, "" if term is None else term, detail))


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
