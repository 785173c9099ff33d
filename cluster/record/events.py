"""A run's timeline: its events.csv, merged from every writer, and the table printed from it.

Every process of a run writes what it saw to its own append-only events.csv
(rafting/records), stamped with wall-clock unix time (wall_time), so the
files merge into one timeline by sorting on it; the merged file's time_s
counts seconds from the run's first row.  Each node reports only what it saw
itself -- its own roles (`candidate`, `leader`, `stepdown`), and, while
leading, the followers it found silent (`failure`) or heard again
(`recovery`) -- and the supervisor reports what it injected (`simulate
failure`, `simulate recovery`, `join`, ...).  Merging keeps every row of the
supervisor and of the nodes, less the repeats that several writers make of
one fact:

- `config`: every member reports each membership change as it learns it;
  the first report of each change is kept.
- `failure` of node X: each new leader finds the same dead X silent again
  (the paper's Table III lists one failure three times); a failure of X is
  kept only if X has shown signs of life since the last kept one (a row it
  wrote itself, its restart, a `simulate recovery`, `join` or `heal`), or
  its `recovery` was reported.  A `recovery` of a node not marked failed is
  a repeat too.
- rows that are equal field for field (the same line read twice).
Two `leader` rows in one term are never merged away: that is a safety
violation for check.py to report, not a duplicate.

Moving the supervisor's events.csv aside is a rename, so a supervisor still
appending to it keeps writing into supervisor-events.csv, and the next merge
picks those rows up.
"""

from __future__ import annotations

import logging
import re
from typing import Iterable

from rafting.records import Event


log = logging.getLogger(__name__)

FAULT_TYPES = ("simulate failure", "simulate recovery", "failure", "recovery")
"""Rows about another process, whose node column the paper prints as its address."""

ROUTINE_TYPES = frozenset({"up", "start", "stop", "first-append", "first-frame", "last-frame"})
"""Left out of the table unless asked for."""

RAFT_TYPES = frozenset({"vote", "vote-refused", "pre-vote", "election", "append-rejected", "truncate"})
"""What a node's core observed (rafting/agent/raft_rows.py): Raft at work,
a dozen rows an election.  Left out of the table unless asked for (`events
--raft`), so that it still reads like the paper's Table III; none of them is
a `failure` row, and nothing counted as one (summary.py, check.py) reads them."""


def shown(e: Event, everything: bool = False, raft: bool = False) -> bool:
    """Is `e` a row of the table (and of `events --json`)?"""
    if everything:
        return True
    if e.type in RAFT_TYPES:
        return raft
    return e.type not in ROUTINE_TYPES


def merged(supervisor: list[Event], nodes: dict[int, list[Event]]) -> list[Event]:
    """The supervisor's rows and every node's, time-ordered, repeats removed (module docstring)."""
    events = list(supervisor)
    for node in sorted(nodes):
        events += nodes[node]
    # Stable sort: at equal times the supervisor's rows first, then by node id.
    events.sort(key=lambda e: e.wall_time)
    return _dedupe(events)


def _dedupe(events: list[Event]) -> list[Event]:
    out: list[Event] = []
    seen: set[Event] = set()
    config = None
    failed: set[int] = set()  # reported failed, no recovery reported since
    alive_since: set[int] = set()  # of those, showed signs of life after the report
    for e in events:
        if e in seen:
            continue
        seen.add(e)
        if e.type == "config":
            if e.detail == config:
                continue
            config = e.detail
        elif e.type == "failure" and e.node is not None:
            if e.node in failed and e.node not in alive_since:
                continue
            failed.add(e.node)
            alive_since.discard(e.node)
        elif e.type == "recovery" and e.node is not None:
            if e.node not in failed:
                continue
            failed.discard(e.node)
            alive_since.discard(e.node)
        elif e.type == "heal":
            alive_since |= failed
        if e.source is not None and e.source in failed:
            alive_since.add(e.source)  # it wrote this row, so it runs
        elif e.source is None and e.type in ("simulate recovery", "join") and e.node in failed:
            alive_since.add(e.node)
        out.append(e)
    return out


def leaders_by_term(events: Iterable[Event]) -> dict[int, list[int]]:
    """term -> the nodes that reported becoming leader in it (ascending)."""
    out: dict[int, set[int]] = {}
    for e in events:
        if e.type == "leader" and e.term is not None:
            who = e.node if e.node is not None else e.source
            if who is not None:
                out.setdefault(e.term, set()).add(who)
    return {t: sorted(out[t]) for t in sorted(out)}


NETWORK_TYPES = ("partition", "isolate", "heal")
"""The supervisor's rows that change who hears whom (`network_cut`)."""

_GROUP = re.compile(r"\[([\d,\s]*)\]")
_ISOLATED = re.compile(r"node (\d+) (?:is )?isolated")


def network_cut(e: Event) -> tuple[frozenset[int], ...] | None:
    """What one of the supervisor's `partition`, `isolate` or `heal` rows
    says holds from then on: the groups cut apart, each hearing only itself
    (the nodes in no group hear each other), or () once healed.  A row
    replaces the state before it whole, as the verbs do (issue 17 item 1):
    `isolate 2` after `partition 0` is the cut {2}, and node 0 is back.
    None: not such a row, or one whose words this does not know.

    The one reader of these rows (cluster/supervisor/faults.py writes them), for every
    wording they have had: the cut comes first, how it was made follows a
    `;` (`network: 0,1 on br0 | 2 on br1`, whose numbers are no groups):

        [0, 1] cut off from [2, 3, 4]; in-process: ...    partition
        [0, 1] | [2, 3, 4]                                 partition, as cluster/supervisor/reach.py describes it
        node 2 isolated; network: link ... down, ...       isolate (a `partition` row naming node 2)
        [2] | [0, 1, 3, 4]                                 isolate, as a cut
    A node's own `partition` row ("dropping traffic with [1, 2]") is not
    one of these: pass the supervisor's rows only."""
    if e.type == "heal":
        return ()
    if e.type not in NETWORK_TYPES:
        return None
    cut = e.detail.split(";", 1)[0]
    groups = tuple(g for g in (frozenset(int(x) for x in re.findall(r"\d+", m)) for m in _GROUP.findall(cut)) if g)
    if groups:
        return groups
    m = _ISOLATED.search(cut)
    if m:
        return (frozenset({int(m.group(1))}),)
    if e.type == "isolate" and e.node is not None:
        return (frozenset({e.node}),)
    return None


def events_table(events: list[Event], latex: bool = False, everything: bool = False, raft: bool = False) -> str:
    """The timeline printed like the paper's Table III: type, node, term, frame,
    the time since the first row (s), and what the row says (its detail).
    Fault rows add the node's address, as the paper names nodes by theirs.
    `raft`: with what the nodes' cores observed (RAFT_TYPES); `everything`:
    every row."""
    t0 = events[0].wall_time if events else 0.0
    header = ("type", "node", "term", "frame", "time_s", "detail")
    rows = []
    for e in events:
        if not shown(e, everything, raft):
            continue
        who = f"{_text(e.node)} ({e.address})" if e.type in FAULT_TYPES and e.address else _text(e.node)
        rows.append((e.type, who, _text(e.term), _text(e.frame), f"{e.wall_time - t0:.3f}", e.detail))
    right = (False, False, True, True, True, False)
    if latex:
        return _latex_table(header, rows, right)
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.rjust(w) if r else c.ljust(w)  # noqa: E731
                                   for c, w, r in zip(cells, widths, right)).rstrip()
    rule = "-" * len(line(header))
    return "\n".join([rule, line(header), rule] + [line(r) for r in rows] + [rule]) + "\n"


def _latex_table(header, rows, right) -> str:
    esc = lambda s: s.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")  # noqa: E731
    spec = "".join("r" if r else "l" for r in right)
    out = [rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(map(esc, header)) + r" \\", r"\midrule"]
    out += [" & ".join(map(esc, r)) + r" \\" for r in rows]
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"


def _text(value) -> str:
    return "" if value is None else str(value)
