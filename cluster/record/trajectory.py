"""A run's committed trajectory: its positions.csv, the union of the nodes' own.

Every node applies the same committed entries to the same integrator, so any
two nodes' positions.csv agree bit for bit on the frames they share (floats
are written as repr, which round-trips exactly, and compared as the text
written).  The run's trajectory is the union of the nodes' views, frame by
frame, taken from the node holding the most rows of that frame (the lowest
id on ties); every inequality found on the way is kept as a disagreement,
never hidden.

Converged (TOLERANCE): every error of a frame below that fraction of the
polygon's radius; agents outside the formation (NaN goal and error) count
in no error.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from rafting.records import VALUE_FIELDS, PositionRow, TornLine, as_int, read_rows

log = logging.getLogger(__name__)

TOLERANCE = 0.02
"""Converged: every error below this fraction of the polygon's radius."""

Frame = dict[int, PositionRow]  # agent -> its row


@dataclass
class NodeView:
    """One positions.csv read back: frame -> agent -> row."""

    frames: dict[int, dict[int, PositionRow]] = field(default_factory=dict)
    duplicates: list[tuple[int, int, bool]] = field(default_factory=list)  # (frame, agent, same values) seen again
    sequence: list[int] = field(default_factory=list)  # frames in file order, a frame's rows counted once
    unreadable: int = 0
    torn: list[TornLine] = field(default_factory=list)  # lines that are no whole rows, read as none
    torn_at: set[int] = field(default_factory=set)  # where they stand: how many of `sequence` come before
    torn_frames: set[int] = field(default_factory=set)  # the frames next to them, which may be short of rows

    @functools.cached_property
    def last_frame(self) -> int | None:
        """(Read once: merging a hundred nodes' views asks it millions of times.)"""
        return max(self.frames) if self.frames else None

    @classmethod
    def read(cls, path: Path) -> "NodeView":
        view = cls()
        if not Path(path).is_file():
            return view
        seen = 0
        for r in read_rows(path, view.torn):
            frame = as_int(r.get("frame"))
            if len(view.torn) > seen:  # a torn line stood between the row before and this one
                seen = len(view.torn)
                view._torn_between(frame)
            if frame is not None and (not view.sequence or view.sequence[-1] != frame):
                view.sequence.append(frame)
            row = PositionRow.parse(r)
            if row is None:
                view.unreadable += 1
                continue
            agents = view.frames.setdefault(row.frame, {})
            if row.agent in agents:
                view.duplicates.append((row.frame, row.agent, agents[row.agent] == row))
                continue
            agents[row.agent] = row
        if len(view.torn) > seen:
            view._torn_between(None)
        return view

    def _torn_between(self, frame: int | None) -> None:
        """A torn line stands before a row of `frame` (None: at the end):
        the frames on either side may each miss the rows it swallowed."""
        self.torn_at.add(len(self.sequence))  # between the last frame so far and the next one
        self.torn_frames.update(f for f in (self.sequence[-1] if self.sequence else None, frame) if f is not None)


@dataclass
class Trajectory:
    """The run's positions.csv: `frames` frame -> agent -> row, `source`
    frame -> the node it was taken from, `disagreements` between nodes."""

    frames: dict[int, Frame]
    source: dict[int, int]
    disagreements: list[dict]

    def rows(self) -> list[PositionRow]:
        return [self.frames[f][a] for f in sorted(self.frames) for a in sorted(self.frames[f])]


def merged(views: dict[int, NodeView]) -> Trajectory:
    """Union of the nodes' own views, frame by frame (module docstring)."""
    frames: dict[int, Frame] = {}
    source: dict[int, int] = {}
    disagreements: list[dict] = []
    for node, view in views.items():
        for frame, agent, same in view.duplicates:
            if not same:
                disagreements.append({"frame": frame, "agent": agent, "node": node, "other": node,
                                      "what": "written twice with different values"})
    all_frames = sorted({f for v in views.values() for f in v.frames})
    for frame in all_frames:
        holders = [n for n in sorted(views) if frame in views[n].frames]
        best = max(holders, key=lambda n: (len(views[n].frames[frame]), -n))
        chosen = views[best].frames[frame]
        frames[frame], source[frame] = chosen, best
        for other in holders:
            if other != best:
                disagreements += _compare(frame, best, chosen, other, views[other])
    if disagreements:
        log.warning("%d disagreement(s) between the nodes' positions", len(disagreements))
    return Trajectory(frames, source, disagreements)


def _compare(frame: int, node: int, rows: Frame, other: int, view: NodeView) -> list[dict]:
    theirs = view.frames[frame]
    at_end = frame == view.last_frame
    alone = set(theirs) == {other}
    out = []
    # A learner's frame holds its own agent alone: the other agents' rows are
    # not missing there, so only its own is compared (a hundred learners'
    # files are merged agent by agent otherwise: minutes of CPU at 100 agents).
    for agent in sorted(theirs) if alone else sorted(set(rows) | set(theirs)):
        mine, yours = rows.get(agent), theirs.get(agent)
        if mine == yours:
            continue
        if yours is None and (at_end or frame in view.torn_frames):
            continue  # that node's file ends in the middle of this frame (killed while writing), or a torn line
        if yours is None and alone:
            continue  # a learner writes its own agent's row alone
        what = ("agent missing" if yours is None or mine is None else
                "differs in " + ", ".join(f for f, a, b in zip(VALUE_FIELDS, mine.values, yours.values) if a != b))
        out.append({"frame": frame, "agent": agent, "node": node, "other": other, "what": what,
                    "values": list(mine.values) if mine else None,
                    "other_values": list(yours.values) if yours else None})
    return out


def final_state(traj: Trajectory) -> tuple[int | None, dict[int, tuple[float, ...]]]:
    """The last frame and its agents' (x, y, goal_x, goal_y, error) as floats."""
    if not traj.frames:
        return None, {}
    last = max(traj.frames)
    return last, {a: row.numbers for a, row in sorted(traj.frames[last].items())}


def in_formation(numbers: tuple[float, ...]) -> bool:
    """(x, y, goal_x, goal_y, error) of an agent with a goal: one in the formation."""
    return math.isfinite(numbers[2]) and math.isfinite(numbers[3])


def max_error(agents: Frame) -> float | None:
    """Largest finite error of a frame (agents outside the formation have NaN)."""
    errors = [e for e in (row.number("error") for row in agents.values()) if math.isfinite(e)]
    return max(errors) if errors else None


def convergence_frame(traj: Trajectory, tol: float) -> int | None:
    """The first frame from which on every (finite) error stays below tol."""
    found = None
    for frame in sorted(traj.frames, reverse=True):
        worst = max_error(traj.frames[frame])
        if worst is None or not worst < tol:
            break
        found = frame
    return found
