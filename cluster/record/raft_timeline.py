"""figures/timeline.png: Raft over time, one lane per node (issue 20 item 6).

What a student needs to see elections: each node's role as a coloured bar
over wall-clock time (follower, pre-candidate, candidate, leader, learner,
paused, and nothing while its process is down), the term written on every
leader's bar, the faults marked where they happened (× a kill or a pause,
+ a restart or SIGCONT, a dotted line across all lanes for a partition,
an isolation or a heal, ▾ a leader finding a node silent -- the paper's
`failure`), and beneath the lanes the commit index against the same time.

Everything is read from the run's records (cluster/record/run.py), nothing new is
written by the nodes for it:

- Roles come from the merged events (cluster/record/events.py): a node's own
  `start`, `pre-vote` (asking / won / lost), `candidate`, `election` (lost),
  `leader`, `stepdown`, `stop` and `config` rows, and the supervisor's
  `simulate failure`, `simulate recovery` and `exit`.  A candidate
  or pre-candidate that hears from a new leader writes no row: it is shown
  as a follower from the first `leader` row of a term at least its own.
- The commit index comes from the committed log (the fullest applied.csv:
  which entry made which frame) placed in time by the frames the event rows
  name -- every row carries the frame its writer had applied, and those of
  the supervisor (which polls the leader) and of the node leading at the
  time are taken: a follower's lags, a learner that just started says 0.
  Between two rows it is drawn as if frames came at an even pace; it is
  only as fine as the rows, and a long run without events draws a straight
  line.  The axis says so.

A swarm of a hundred nodes gets MAX_LANES lanes: every node that ever led,
campaigned or was hit by a fault, then the lowest ids; the title says how
many were left out.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.patches import Patch

from cluster.record.events import network_cut
from cluster.record.run import Run
from cluster.rundir import RunDir
from rafting.records import AppliedRow, Event

log = logging.getLogger(__name__)

FIGURE = "timeline.png"
MAX_LANES = 32

ROLE_COLOURS = {
    "follower": "#c7d3e0",
    "learner": "#e3e8d5",
    "pre-candidate": "#f6c889",
    "candidate": "#ee8a2a",
    "leader": "#2a9d48",
    "paused": "#9b7fc8",
}
"""Role -> its colour on a lane; a node that is down has no bar."""

FRAME_KINDS = ("step", "close")
"""applied.csv kinds that end a frame (leader control: step; agent control: close)."""

_CONFIG = re.compile(r"voters \[([\d,\s]*)\] learners \[([\d,\s]*)\]")


@dataclass(frozen=True)
class Segment:
    start: float  # seconds since the run's first row
    end: float
    role: str
    term: int | None = None


@dataclass(frozen=True)
class Mark:
    at: float
    node: int | None  # None: across every lane
    kind: str  # "fault", "recovery", "failure", "network"
    label: str = ""


@dataclass
class Timeline:
    end: float = 0.0
    lanes: dict[int, list[Segment]] = field(default_factory=dict)
    marks: list[Mark] = field(default_factory=list)
    commit: list[tuple[float, int]] = field(default_factory=list)  # (seconds, commit index)
    hidden: int = 0  # nodes left without a lane (MAX_LANES)


# --- reading ----------------------------------------------------------------------------


def build(run: RunDir) -> Timeline:
    run = Run.of(run)
    events = run.events
    if not events:
        return Timeline()
    origin = events[0].wall_time
    # The founders' first voting_set() vote, the rest learn (rafting/agent/node.py); `config` rows say what follows.
    founders = sorted(run.node_ids())[:run.settings().cluster.agents]
    learners = set(founders[run.settings().cluster.voting_set():])
    tl = Timeline(end=events[-1].wall_time - origin)
    tl.lanes = roles(events, run.node_ids(), learners, origin)
    tl.marks = marks(events, origin)
    tl.commit = commit_curve(events, run.applied, origin)
    shown = _chosen(tl)
    tl.hidden = len(tl.lanes) - len(shown)
    tl.lanes = {n: tl.lanes[n] for n in shown}
    return tl


def roles(events: list[Event], nodes: list[int], learners: set[int], origin: float) -> dict[int, list[Segment]]:
    """node -> its role over time (the module docstring says from which rows)."""
    lanes = _Lanes(nodes, learners)
    for e in events:
        t = e.wall_time - origin
        node = e.node if e.node is not None else e.source
        own = e.source is not None and e.source == node
        if e.type == "config":
            m = _CONFIG.search(e.detail)
            if m:
                lanes.learners = {int(x) for x in re.findall(r"\d+", m.group(2))}
                for n in set(lanes.now) | lanes.learners:
                    if lanes.now.get(n) in ("follower", "learner"):
                        lanes.set(n, t, lanes.resting(n), lanes.term.get(n))
            continue
        if node is None:
            continue
        if e.term is not None and own:
            lanes.term[node] = max(lanes.term.get(node, 0), e.term)
        role = _role_after(e, own, lanes.now.get(node), lanes.resting(node))
        if role is not None:
            lanes.set(node, t, role, e.term)
        if e.type == "leader" and e.term is not None:
            for other, now in list(lanes.now.items()):
                if other != node and now in ("candidate", "pre-candidate") and lanes.term.get(other, 0) <= e.term:
                    lanes.set(other, t, lanes.resting(other), e.term)
    return lanes.close(events[-1].wall_time - origin if events else 0.0)


def _role_after(e: Event, own: bool, now: str | None, resting: str) -> str | None:
    """The role `e` puts its node in, or None if it changes none."""
    kind, detail = e.type, e.detail
    if own:
        if kind == "start":
            return resting
        if kind == "pre-vote":
            if detail.startswith("asking"):
                return "pre-candidate"
            return None if detail.startswith("won") else resting if detail.startswith("lost") else None
        if kind == "candidate":
            return "candidate"
        if kind == "leader":
            return "leader"
        if kind in ("stepdown", "election"):
            return resting
        if kind == "stop":
            return "down"
        return None
    if e.source is not None:
        return None  # another node's row about this one (a `failure`, say): no role of its
    if kind == "simulate failure":
        return "paused" if "SIGSTOP" in detail else "down"
    if kind == "simulate recovery" and "SIGCONT" in detail and now == "paused":
        return resting
    if kind == "exit":
        return "down"
    return None


class _Lanes:
    def __init__(self, nodes: list[int], learners: set[int]) -> None:
        self.learners = set(learners)
        self.now: dict[int, str] = {}
        self.since: dict[int, tuple[float, int | None]] = {}
        self.term: dict[int, int] = {}
        self.done: dict[int, list[Segment]] = {n: [] for n in nodes}

    def resting(self, node: int) -> str:
        return "learner" if node in self.learners else "follower"

    def set(self, node: int, t: float, role: str, term: int | None) -> None:
        if self.now.get(node) == role and role != "leader":
            return
        self._end(node, t)
        self.done.setdefault(node, [])
        if role == "down":
            self.now.pop(node, None)
            return
        self.now[node] = role
        self.since[node] = (t, term)

    def _end(self, node: int, t: float) -> None:
        role = self.now.get(node)
        if role is not None:
            start, term = self.since[node]
            if t > start:
                self.done[node].append(Segment(start, t, role, term))

    def close(self, end: float) -> dict[int, list[Segment]]:
        for node in list(self.now):
            self._end(node, end)
        return {n: self.done[n] for n in sorted(self.done)}


def marks(events: list[Event], origin: float) -> list[Mark]:
    out = []
    for e in events:
        t = e.wall_time - origin
        if e.source is None and e.type == "simulate failure":
            out.append(Mark(t, e.node, "fault", e.detail))
        elif e.source is None and e.type == "simulate recovery":
            out.append(Mark(t, e.node, "recovery", e.detail))
        elif e.type == "failure":
            out.append(Mark(t, e.node, "failure"))
        elif e.source is None and network_cut(e) is not None:
            out.append(Mark(t, None, "network", e.type))
    return out


def commit_curve(events: list[Event], applied: dict[int, list[AppliedRow]], origin: float) -> list[tuple[float, int]]:
    """(seconds, commit index) at each frame, placed in time by the rows that
    name frames (the module docstring): [] if no node's applied.csv starts
    at the log's beginning."""
    index_of = _index_of_frame(applied)
    if not index_of:
        return []
    anchors: list[tuple[float, int]] = []
    leader = None  # the node leading now, by its rows: its frame is the committed one
    for e in events:
        if e.type == "leader" and e.source is not None:
            leader = e.source
        taken = e.source is None or e.source == leader  # a follower's frame lags, a new learner's is 0
        if leader is not None and _ends_lead(e, leader):
            leader = None  # after its own last row, which still names its frame
        if not taken:
            continue
        if e.frame is None or e.frame not in index_of:
            continue
        t = e.wall_time - origin
        if not anchors or e.frame > anchors[-1][1]:
            anchors.append((t, e.frame))
        elif e.frame == anchors[-1][1]:
            anchors.append((t, e.frame))  # still there: the frame stood still until now
    points: list[tuple[float, int]] = []
    for (t0, f0), (t1, f1) in zip(anchors, anchors[1:]):
        for f in range(f0, f1):
            if f in index_of:
                points.append((t0 + (t1 - t0) * (f - f0) / (f1 - f0), index_of[f]))
        if f1 == f0:
            points.append((t0, index_of[f0]))
    if anchors:
        points.append((anchors[-1][0], index_of[anchors[-1][1]]))
    return points


def _ends_lead(e: Event, leader: int) -> bool:
    if e.source == leader:
        return e.type in ("stepdown", "stop")
    return e.source is None and e.node == leader and e.type in ("exit", "simulate failure")


def _index_of_frame(applied: dict[int, list[AppliedRow]]) -> dict[int, int]:
    """frame -> the log index of the entry that made it, from the applied.csv
    that holds the most of the log from its first entry (a node that
    installed a snapshot cannot count frames from the start)."""
    best: dict[int, AppliedRow] = {}
    for rows in applied.values():
        entries = {r.index: r for r in rows if not r.restart}
        if entries and min(entries) <= 1 and len(entries) > len(best):
            best = entries
    out: dict[int, int] = {}
    frame = None
    for index in sorted(best):
        kind = best[index].kind
        if kind == "init":
            frame = 0
        elif kind in FRAME_KINDS and frame is not None:
            frame += 1
        else:
            continue
        out.setdefault(frame, index)
    return out


def _chosen(tl: Timeline) -> list[int]:
    """The nodes that get a lane: those that did more than follow, then the lowest ids."""
    busy = {n for n, segs in tl.lanes.items() if any(s.role not in ("follower", "learner") for s in segs)}
    busy |= {m.node for m in tl.marks if m.node is not None and m.node in tl.lanes}
    rest = [n for n in sorted(tl.lanes) if n not in busy]
    return sorted(sorted(busy)[:MAX_LANES] + rest[:max(0, MAX_LANES - len(busy))])


# --- drawing ----------------------------------------------------------------------------


def draw(run: RunDir, tl: Timeline | None = None) -> Path | None:
    """figures/timeline.png (None, and a warning, if the run has no events)."""
    tl = build(run) if tl is None else tl
    if not tl.lanes:
        log.warning("%s has no events to draw a timeline from", run.path)
        return None
    lanes = sorted(tl.lanes, reverse=True)  # node 0 on top
    row = {n: k for k, n in enumerate(lanes)}
    fig = Figure(figsize=(10, 3.2 + 0.32 * len(lanes)), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[max(2, 0.32 * len(lanes)), 1.6])
    for node, segments in tl.lanes.items():
        y = row[node]
        for s in segments:
            top.broken_barh([(s.start, s.end - s.start)], (y - 0.4, 0.8), facecolors=ROLE_COLOURS[s.role])
            if s.role == "leader" and s.term is not None:
                top.text(s.start, y, f" t{s.term}", va="center", ha="left", fontsize=8, color="white",
                         clip_on=True)
    _draw_marks(top, tl.marks, row)
    top.set_yticks(range(len(lanes)), [f"node {n}" for n in lanes])
    top.set_ylim(-0.7, len(lanes) - 0.3)
    title = "Raft roles over time (tN: the leader's term)"
    if tl.hidden:
        title += f"; {tl.hidden} more nodes that only followed are not shown"
    top.set_title(title)
    top.legend(handles=[Patch(facecolor=c, label=r) for r, c in ROLE_COLOURS.items()]
               + _mark_handles(tl.marks), fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if tl.commit:
        bottom.step([t for t, _ in tl.commit], [i for _, i in tl.commit], where="post", color="black")
    else:
        bottom.text(0.5, 0.5, "no applied.csv from the log's start: no commit index", ha="center",
                    transform=bottom.transAxes)
    bottom.set_ylabel("commit index")
    bottom.set_xlabel("time since the run's first row (s); commit index placed by the frames event rows name")
    bottom.grid(True, alpha=0.3)
    bottom.set_xlim(0, max(tl.end, 1e-3))
    run.figures.mkdir(parents=True, exist_ok=True)
    path = run.figures / FIGURE
    fig.savefig(path, dpi=100)
    return path


MARK_STYLE = {
    "fault": dict(marker="X", color="black", markersize=9),
    "recovery": dict(marker="P", color="black", markersize=9),
    "failure": dict(marker="v", color="#c0392b", markersize=7),
}
MARK_WORDS = {"fault": "fault injected", "recovery": "restart / SIGCONT", "failure": "found silent (failure)",
              "network": "partition / heal"}


def _draw_marks(ax, marks: list[Mark], row: dict[int, int]) -> None:
    for m in marks:
        if m.kind == "network":
            ax.axvline(m.at, color="#555555", linestyle=":", linewidth=1.2)
            ax.text(m.at, len(row) - 0.35, f" {m.label}", fontsize=7, va="bottom", color="#555555")
        elif m.node in row:
            ax.plot([m.at], [row[m.node]], linestyle="none", zorder=5, **MARK_STYLE[m.kind])


def _mark_handles(marks: list[Mark]) -> list:
    from matplotlib.lines import Line2D

    kinds = sorted({m.kind for m in marks})
    out = []
    for kind in kinds:
        if kind == "network":
            out.append(Line2D([], [], color="#555555", linestyle=":", label=MARK_WORDS[kind]))
        else:
            out.append(Line2D([], [], linestyle="none", label=MARK_WORDS[kind], **MARK_STYLE[kind]))
    return out
