"""A run's failure table held against what happened to it: which `failure`
rows a fault explains, how long each took to appear, and which no fault
explains -- the rows a healthy run must not have (issue 22: the paper's
Table III, where a failure row means a failure).

A node X is down from a fault until it shows signs of life again:

- the fault: the supervisor's `simulate failure` of X (a kill, or SIGSTOP),
  or its `exit` row for a process of X that ended without being stopped by
  the supervisor or a test harness (a crash);
- signs of life: a row X wrote itself (but its `stop`, the last words of a
  process ending, as one a SIGTERM kill ends does), or the supervisor's
  `simulate recovery` or `join` of X.

The first `failure` row of X while it is down is that fault's detection
(`Detection.row`, `delay_s` after the fault); later ones while it stays down
are repeats (another leader finding the same dead X).  A `failure` row of a
node that is not down is unexplained.  Read off the merged timeline, with
each row's writer (`Run.events`), not off events.csv, which keeps no writer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rafting.records import Event

ASKED = "(stopped by the "  # an `exit` row's words for a process the supervisor (or a test harness) stopped


@dataclass
class Detection:
    fault: Event  # the `simulate failure` (or crash `exit`) row
    row: Event | None = None  # the first `failure` row of the node after it
    repeats: int = 0

    @property
    def delay_s(self) -> float | None:
        return None if self.row is None else self.row.wall_time - self.fault.wall_time


@dataclass
class FailureTable:
    detections: list[Detection] = field(default_factory=list)
    unexplained: list[Event] = field(default_factory=list)

    def of(self, node: int) -> list[Detection]:
        return [d for d in self.detections if d.fault.node == node]


def judge(events: list[Event]) -> FailureTable:
    """`events`: a run's merged timeline, time-ordered (module docstring)."""
    table = FailureTable()
    down: dict[int, Detection] = {}
    for e in events:
        if e.source is not None and e.source in down and e.type != "stop":
            del down[e.source]  # it wrote this row, so it runs
        if e.node is None:
            continue
        if e.source is None and e.type in ("simulate recovery", "join"):
            down.pop(e.node, None)
        elif e.source is None and e.node not in down and (
                (e.type == "simulate failure" and e.detail != "SIGCONT")
                or (e.type == "exit" and ASKED not in e.detail)):
            down[e.node] = Detection(e)
            table.detections.append(down[e.node])
        elif e.type == "failure":
            seen = down.get(e.node)
            if seen is None:
                table.unexplained.append(e)
            elif seen.row is None:
                seen.row = e
            else:
                seen.repeats += 1
    return table
