"""How each node process of a finished run ended, and whether the run asked for it.

A node process ends one of three ways: it stops when asked (SIGTERM from
`down`, `leave`, the test harness, or its supervisor gone) and writes its
last `stop` row, "exit code 0"; a fault of the run's own ends it (a `kill`
of the schedule, of chaos, of a shell -- cluster/supervisor/watch.py records a kill
from outside as a `simulate failure` too); or something went wrong: it
stopped itself on a failure ("exit code 4: disk full: ..."; 5, an internal
error; 2 or 3, it could not open its storage or its port), it died of a
signal nobody recorded, or it hung and was SIGKILLed when asked to stop.
The last kind is what a run's verdict must name, whether or not the node
was back by the end: a run a node crashed in is not one where every node
kept running, and a crashed node's files often look like a killed one's.

What each process said and what was seen of it come from two writers:
the node's own `start` and `stop` rows (nodes/<id>/events.csv), and the
supervisor's `simulate failure` and `exit` rows ("exit status 4: ...",
"killed by SIGKILL", "... (stopped by the supervisor)").  A run without a
supervisor (a test's cluster/testbed, or one whose supervisor died) has
only the first; the rule reads whatever there is:

- a process begins at its `start` row, or -- one that exited before it
  could write one (a port in use) -- at its `exit` row;
- it ended unasked if its `stop` row says a non-zero exit code, its `exit`
  row a non-zero status or a signal (but SIGTERM or SIGINT when the
  supervisor asked it to stop: it was still starting, before its handler),
  or it has neither (its next `start`, or the run's end, came first);
- unless a `simulate failure` (but SIGSTOP, which ends nothing) of that
  node came after the process began and before it ended.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from cluster.record.run import Run
from rafting.records import Event

SHOWN = 5

_CODE = re.compile(r"exit (?:code|status) (-?\d+)(?::\s*(.*))?")
_SIGNAL = re.compile(r"killed by (SIG[A-Z0-9]+)")
_ASKED = re.compile(r"\(stopped by the [a-z]+")  # the supervisor's (or the test harness's) own stop
_ASKED_SIGNALS = ("SIGTERM", "SIGINT")


@dataclass
class Process:
    """One process of a node, as its rows and the supervisor's tell it."""

    node: int
    began: float  # its start row's time (or its exit row's, if it wrote no start row)
    stop: Event | None = None  # its own last words
    exit: Event | None = None  # the supervisor's
    fault: Event | None = None  # the run's fault that ended it

    @property
    def unasked(self) -> str | None:
        """How it ended, if nobody asked it to (module docstring); None if asked."""
        if self.exit is not None:
            sig = _SIGNAL.search(self.exit.detail)
            asked = _ASKED.search(self.exit.detail) is not None
            if sig and not (asked and sig.group(1) in _ASKED_SIGNALS):
                after = "after its stop row" if self.stop is not None else "without a stop row"
                why = ": it did not stop when asked" if asked else ""
                return f"killed by {sig.group(1)} {after}{why}"
            code = _CODE.search(self.exit.detail)
            if code and int(code.group(1)) != 0:
                return _exited(code)
        if self.stop is not None:
            code = _CODE.search(self.stop.detail)
            return _exited(code) if code and int(code.group(1)) != 0 else None
        if self.exit is not None:
            return None  # exit status 0 (or asked), its stop row lost -- to a full disk, say
        return "never reached its stop row"

    @property
    def ended(self) -> float | None:
        last = self.exit or self.stop
        return last.wall_time if last is not None else None


def _exited(code: re.Match) -> str:
    return f"exited with code {code.group(1)}" + (f" ({code.group(2)})" if code.group(2) else "")


def processes(run: Run) -> dict[int, list[Process]]:
    """node -> its processes, in the order they ran."""
    supervisor: dict[int, list[Event]] = {}
    for e in run.supervisor_events:
        if e.node is not None and e.type in ("simulate failure", "exit"):
            supervisor.setdefault(e.node, []).append(e)
    out = {}
    for node in sorted(set(run.node_ids()) | set(supervisor)):
        own = [e for e in run.node_events.get(node, []) if e.type in ("start", "stop")]
        # At one time the supervisor's row first: it records a kill before it sends it.
        rows = sorted([(e.wall_time, 0, e) for e in supervisor.get(node, [])] + [(e.wall_time, 1, e) for e in own],
                      key=lambda r: r[:2])
        out[node] = _story(node, [e for _, _, e in rows])
    return out


def _story(node: int, rows: list[Event]) -> list[Process]:
    done: list[Process] = []
    current: Process | None = None
    fault: Event | None = None  # a kill while no process ran: it ends the next one (killed as it started)
    for e in rows:
        if e.type == "start":
            if current is not None:
                done.append(current)  # it ended unseen: its next start is all there is
            current, fault = Process(node, e.wall_time, fault=fault), None
        elif e.type == "stop":
            if current is None:
                current = Process(node, e.wall_time, fault=fault)  # its start row lost (torn)
                fault = None
            current.stop = e
        elif e.type == "simulate failure":
            if "SIGSTOP" in e.detail:
                continue  # a pause ends nothing
            if current is not None:
                current.fault = current.fault or e
            else:
                fault = fault or e
        elif e.type == "exit":
            if current is None:
                current, fault = Process(node, e.wall_time, fault=fault), None  # it exited before its start row
            current.exit = e
            done.append(current)
            current = None
    if current is not None:
        done.append(current)
    return done


def unasked(stories: dict[int, list[Process]]) -> list[tuple[Process, str]]:
    """The processes that ended unasked, with how, that no fault of the run's explains."""
    return [(p, how) for ps in stories.values() for p in ps if (how := p.unasked) is not None and p.fault is None]


def last_end(ps: list[Process]) -> str | None:
    """How the last of a node's processes `ps` ended, in a few words, if it
    was not asked to (None: it stopped when asked, or never ran)."""
    if not ps:
        return None
    p = ps[-1]
    how = p.unasked
    if how is None:
        return None
    if p.fault is not None:
        return f"killed by the run's faults ({p.fault.detail})"
    return f"{how}, no fault of the run's"


def verdict(out, run: Run) -> None:
    """The `no unplanned exit` line (module docstring)."""
    stories = processes(run)
    count = sum(len(ps) for ps in stories.values())
    what = ("every node process ended when asked (exit code 0) or by the run's own faults "
            "(`simulate failure` rows)")
    if not count:
        out.skipped("no unplanned exit", f"{what}: no node's start row or exit row to judge by")
        return
    times = [e.wall_time for events in run.node_events.values() for e in events]
    times += [e.wall_time for e in run.supervisor_events]
    origin = min(times)
    faulted = sum(1 for ps in stories.values() for p in ps if p.fault is not None and p.unasked is not None)
    # A node whose last process still runs (check of a run not yet down) has not ended at all.
    running = {n for n, ps in stories.items() if ps and ps[-1].ended is None and run.node_pid(n) is not None}
    bad = [(p, how) for p, how in unasked(stories) if not (p.node in running and p is stories[p.node][-1])]
    still = f"; {len(running)} still running, not judged: {sorted(running)}" if running else ""
    if bad:
        named = "; ".join(f"node {p.node} {how}" + (f" at {p.ended - origin:.1f} s" if p.ended is not None
                                                     else f" (started at {p.began - origin:.1f} s)")
                          for p, how in bad[:SHOWN])
        out.failed("no unplanned exit", f"{what}: {len(bad)} ended unasked, no fault of the run's: {named}"
                   + ("; ..." if len(bad) > SHOWN else "") + still)
    else:
        out.passed("no unplanned exit", f"{what} ({count} process(es) of {len(stories)} node(s); "
                   f"{faulted} ended by the run's faults{still})")
