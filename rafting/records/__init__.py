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

from .files import (
    TAIL_BYTES, CsvLog, EventLog, NumberLog, RecordError, write_table, write_whole, write_whole_or_over,
)
from .rows import (
    APPLIED_FIELDS, EVENT_FIELDS, NO_NEWLINE, POSITION_FIELDS, RESTART, VALUE_FIELDS, AppliedRow, Event,
    PositionRow, TornLine, as_float, as_int, not_whole, read_applied, read_events, read_positions, read_rows,
    restart_row,
)

__all__ = [
    "APPLIED_FIELDS", "EVENT_FIELDS", "NO_NEWLINE", "POSITION_FIELDS", "RESTART", "TAIL_BYTES", "VALUE_FIELDS",
    "AppliedRow", "CsvLog", "Event", "EventLog", "NumberLog", "PositionRow", "RecordError", "TornLine",
    "as_float", "as_int", "not_whole", "read_applied", "read_events", "read_positions", "read_rows",
    "restart_row", "write_table", "write_whole", "write_whole_or_over",
]
