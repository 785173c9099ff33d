"""What the core observed, as events.csv rows a student can read (issue 20 item 5).

The core hands its observations out in each Ready (rafting/raft/observations.py);
this turns them into rows:

    vote             granted to 2 for term 5             (a pre-vote: "pre-vote granted to ...")
    vote-refused     refused to 2 for term 5: stale log (its last entry 3 of term 2, ours 4 of term 2)
                     ignored 3's vote request for term 5: leader lease (...)  (not answered, §4.2.3)
    pre-vote         asking 2, 3, 4, 5 for term 6  /  won for term 6: granted by 1, 2, 3
    election         lost term 6: refused by 2, 3; granted by 1
    append-rejected  from leader 2 at index 12 (term 4): our log ends at 10
    truncate         discarding log entries 101..126: entry 101 is of term 3 here, of term 4 at leader 2

An election that is won is the `leader` row, one that begins is the
`candidate` row, and why a leader stepped down is its `stepdown` row's
detail (Telemetry writes those): none is written twice.  The row's
node is the writer; the term is the one asked for (votes, rounds), else the
writer's.  None of them is a `failure` row: the paper's failure table and
the run's checks count those alone.

What it costs: nothing in steady state (a heartbeat or an accepted append
observes nothing; the driver makes one truth test of an empty list per
Ready).  At a leader change each follower writes a row or two.  A storm --
a node cut off and pre-voting every election timeout, a learner starved
and probed again and again -- is held to BURST rows of a type per WINDOW_S
on each node, and a row the same as the one last written of its type in the
window is a repeat (a starved learner answers ten queued probes at once,
each rejected alike): the rest are counted, and once the window ends (the
next tick looks) one row says how many were held back and what the last of
them said, so no count is lost and the file grows by at most BURST + 1 rows
a second a type.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from rafting.raft.observations import (
    AppendRejected, LogTruncated, Observation, RoundEnded, RoundStarted, SteppedDown, VoteCast,
)

BURST = 10
"""Rows of one type a node writes one by one within a window..."""

WINDOW_S = 1.0
"""... of this many seconds; the rest are counted and told in one row."""

Write = Callable[[str, str, int | None], None]
"""(type, detail, term or None for the writer's own) -> one events.csv row."""


class RaftRows:
    def __init__(self, write: Write, clock: Callable[[], float] = time.monotonic,
                 burst: int = BURST, window_s: float = WINDOW_S) -> None:
        self._write = write
        self._clock = clock
        self._burst = burst
        self._window_s = window_s
        self._windows: dict[str, _Window] = {}
        self._held = 0  # rows held back in all windows: 0 most of the time, and then flush is one test

    def observed(self, observations: Iterable[Observation]) -> None:
        for obs in observations:
            row = describe(obs)
            if row is not None:
                self._row(*row)

    def flush(self, everything: bool = False) -> None:
        """Tell what was held back in windows that ended (all of it if
        `everything`: the node is stopping)."""
        if not self._held:
            return
        now = self._clock()
        for kind, window in self._windows.items():
            if window.held and (everything or now - window.start >= self._window_s):
                self._tell_held(kind, window, now)

    def _row(self, kind: str, detail: str, term: int | None) -> None:
        now = self._clock()
        window = self._windows.get(kind)
        if window is None:
            window = self._windows[kind] = _Window(now)
        elif now - window.start >= self._window_s:
            if window.held:
                self._tell_held(kind, window, now)
            window.start, window.written, window.last_written = now, 0, ""
        if window.written < self._burst and detail != window.last_written:
            window.written += 1
            window.last_written = detail
            self._write(kind, detail, term)
            return
        window.held += 1
        window.last = detail
        self._held += 1

    def _tell_held(self, kind: str, window: _Window, now: float) -> None:
        held, last = window.held, window.last
        self._held -= held
        window.held, window.last = 0, ""
        self._write(kind, f"{held} more {kind} row{'s' if held != 1 else ''} within {now - window.start:.1f} s "
                    f"held back (repeats, or past {self._burst} a {self._window_s:g} s); the last: {last}", None)


class _Window:
    __slots__ = ("start", "written", "held", "last", "last_written")

    def __init__(self, start: float) -> None:
        self.start = start
        self.written = 0
        self.held = 0
        self.last = ""
        self.last_written = ""  # a row the same as this one, in the same window, is counted, not written


def describe(obs: Observation) -> tuple[str, str, int | None] | None:
    """(type, detail, term) of the row for `obs`, or None where another row tells it."""
    if isinstance(obs, VoteCast):
        return _vote(obs)
    if isinstance(obs, RoundStarted):
        if not obs.pre_vote:
            return None  # the `candidate` row
        how = " (a leadership transfer)" if obs.transfer else ""
        return "pre-vote", f"asking {_ids(obs.asked)} for term {obs.term}{how}", obs.term
    if isinstance(obs, RoundEnded):
        if obs.won and not obs.pre_vote:
            return None  # the `leader` row
        votes = f"granted by {_ids(obs.granted)}"
        if not obs.won:
            votes = f"refused by {_ids(obs.refused)}; {votes}"
        if obs.pre_vote:
            return "pre-vote", f"{'won' if obs.won else 'lost'} for term {obs.term}: {votes}", obs.term
        return "election", f"lost term {obs.term}: {votes}", obs.term
    if isinstance(obs, AppendRejected):
        return "append-rejected", _rejection(obs), None
    if isinstance(obs, SteppedDown):
        return None  # the `stepdown` row's detail (Telemetry.observe)
    if isinstance(obs, LogTruncated):
        return "truncate", (f"discarding log entries {obs.first}..{obs.last}: entry {obs.first} is of term "
                            f"{obs.ours} here, of term {obs.theirs} at leader {obs.leader}"), None
    return None


def _vote(obs: VoteCast) -> tuple[str, str, int | None]:
    pre = "pre-vote " if obs.pre_vote else ""
    if obs.granted:
        return "vote", f"{pre}granted to {obs.candidate} for term {obs.term}", obs.term
    reason = (obs.reason.value if obs.reason else "refused") + (f" ({obs.why})" if obs.why else "")
    if not obs.answered:
        what = "pre-vote" if obs.pre_vote else "vote"
        return "vote-refused", f"ignored {obs.candidate}'s {what} request for term {obs.term}: {reason}", obs.term
    return "vote-refused", f"{pre}refused to {obs.candidate} for term {obs.term}: {reason}", obs.term


def _rejection(obs: AppendRejected) -> str:
    if obs.stale_term:
        return f"from {obs.leader} of term {obs.term}: our term is later"
    where = f"from leader {obs.leader} at index {obs.prev_log_index} (term {obs.prev_log_term}): "
    if obs.ours is None:
        return where + f"our log ends at {obs.last_index}"
    return where + f"we hold term {obs.ours} there"


def _ids(ids: tuple[int, ...]) -> str:
    return ", ".join(map(str, ids)) if ids else "none"
