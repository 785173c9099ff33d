"""A finished run's view, read once (cluster/run.py's Run): the committed
trajectory frame by frame, the merged events, and the lanes rebuilt from
the events by the timeline figure's own reading (cluster/record/raft_timeline.py:
`roles`, and `commit_curve` for the leader's commit index), so the page's
lanes and figures/timeline.png tell the same story.

Positions are kept by frame and events by time; a run's clock joins them:
every event row carries the frame it was written at, so the frame at a
time is the last event's frame before it, counted on at the run's dt after
the last event (frames stop while there is no leader, and only events
mark that).  What a replay cannot know it leaves out: a follower's
commit and applied index at a past moment are in no file, so its rows say
None there (the leader's row has the run's commit index).
"""

from __future__ import annotations

import bisect

from cluster.status import ROW_KEYS
from cluster.record.raft_timeline import commit_curve, roles
from cluster.web.lanes import Lanes
from cluster.web.live import SHOWN_EVENTS, TRAIL, event_row

STATE_OF_ROLE = {"down": "exited", "paused": "stopped", "left": "left"}


class NotLive(Exception):
    """An action asked of a replay."""


class ReplayView:
    live = False

    def __init__(self, run) -> None:
        self.run = run
        settings = run.settings()
        self.dt = settings.formation.dt
        self.frames = run.committed.frames  # frame -> agent -> PositionRow
        self.frame_numbers = sorted(self.frames)
        events = run.events
        self.origin = events[0].wall_time if events else 0.0
        self.events = [event_row(_as_dict(e), self.origin, "node" if e.source is not None else "supervisor")
                       for e in events]
        self.event_times = [e["t"] for e in self.events]
        founders = sorted(run.node_ids())[:settings.cluster.agents]
        learners = set(founders[settings.cluster.voting_set():])
        self.lanes = _lanes(roles(events, run.node_ids(), learners, self.origin),
                            events[-1].wall_time - self.origin if events else 0.0)
        self.commits = commit_curve(events, run.applied, self.origin)  # [(t, commit index)]
        self.commit_times = [c[0] for c in self.commits]
        self.clock = _clock(self.events)
        last = self.frame_numbers[-1] if self.frame_numbers else 0
        t_last, f_last = self.clock[-1] if self.clock else (0.0, self.frame_numbers[0] if self.frame_numbers else 0)
        self.duration = t_last + max(0, last - f_last) * self.dt
        self.lanes.close(self.duration)

    async def act(self, request: dict) -> dict:
        raise NotLive(f"{self.run.path} is a finished run: a replay takes no action")

    async def look(self, frame: int | None = None, t: float | None = None) -> dict:
        if t is None:
            t = self.time_at(frame) if frame is not None else self.duration
        if frame is None:
            frame = self.frame_at(t)
        frame = self._nearest(frame)
        rows = self.frames.get(frame, {}) if frame is not None else {}
        positions = [{"agent": a, **{k: _number(getattr(r, k)) for k in ("x", "y", "goal_x", "goal_y", "error")}}
                     for a, r in sorted(rows.items())]
        nodes = [self._row(n, t) for n in self.run.node_ids()]
        leaders = [r for r in nodes if r["role"] == "leader"]
        leader = max(leaders, key=lambda r: r["term"] or 0) if leaders else None
        i = bisect.bisect_right(self.commit_times, t) - 1
        if leader is not None and i >= 0:
            leader["commit"] = self.commits[i][1]
        shown = self.events[: bisect.bisect_right(self.event_times, t)]
        errors = [p["error"] for p in positions if p["error"] is not None]
        return {"live": False, "t": t, "frame": frame, "term": max((r["term"] or 0 for r in nodes), default=0),
                "leader": leader["id"] if leader else None, "nodes": nodes, "positions": positions,
                "position_frame": frame, "max_error": max(errors) if errors else None,
                "trails": self._trails(frame), "events": shown[-SHOWN_EVENTS:]}

    async def timeline(self) -> dict:
        return {"live": False, "lanes": self.lanes.as_json(), "t": self.duration, "duration": self.duration,
                "clock": self.clock, "first_frame": self.frame_numbers[0] if self.frame_numbers else None,
                "last_frame": self.frame_numbers[-1] if self.frame_numbers else None}

    # --- time and frames -----------------------------------------------------------------

    def frame_at(self, t: float) -> int | None:
        """The frame at `t`: between two points of the clock, counted on evenly."""
        if not self.frame_numbers:
            return None
        times = [c[0] for c in self.clock]
        i = bisect.bisect_right(times, t) - 1
        if i < 0:
            return self.frame_numbers[0]
        t0, f0 = self.clock[i]
        if i + 1 < len(self.clock):
            t1, f1 = self.clock[i + 1]
            frame = f0 + int((f1 - f0) * (t - t0) / (t1 - t0)) if t1 > t0 else f1
        else:
            frame = f0 + int((t - t0) / self.dt)
        return min(frame, self.frame_numbers[-1])

    def time_at(self, frame: int) -> float:
        """The first moment the run was at `frame` (the inverse of frame_at)."""
        if self.clock and frame <= self.clock[0][1]:
            return self.clock[0][0]
        for (t0, f0), (t1, f1) in zip(self.clock, self.clock[1:]):
            if f0 <= frame <= f1 and f1 > f0:
                return t0 + (t1 - t0) * (frame - f0) / (f1 - f0)
        if self.clock and frame >= self.clock[-1][1]:
            t0, f0 = self.clock[-1]
            return min(self.duration, t0 + (frame - f0) * self.dt)
        return 0.0

    def _nearest(self, frame: int | None) -> int | None:
        if frame is None or not self.frame_numbers or frame in self.frames:
            return frame
        i = min(bisect.bisect_left(self.frame_numbers, frame), len(self.frame_numbers) - 1)
        return self.frame_numbers[i]

    def _row(self, node: int, t: float) -> dict:
        role, term = self.lanes.at(node, t) or ("down", None)  # (not started yet)
        term = term or None  # the timeline knows a follower's term only from its start row: 0
        state = STATE_OF_ROLE.get(role, "running")
        row = dict.fromkeys(ROW_KEYS) | {"id": node, "address": "", "state": state, "alive": state != "exited",
                                         "term": term, "role": role if state == "running" else None}
        if state != "running":
            row["why"] = {"exited": "process gone", "stopped": "stopped (SIGSTOP)", "left": "left the cluster"}[state]
        return row

    def _trails(self, frame: int | None) -> dict[str, list]:
        if frame is None:
            return {}
        i = bisect.bisect_right(self.frame_numbers, frame)
        trails: dict[str, list] = {}
        for f in self.frame_numbers[max(0, i - TRAIL): i]:
            for a, r in self.frames[f].items():
                trails.setdefault(str(a), []).append([_number(r.x), _number(r.y)])
        return trails


def _lanes(segments: dict, end: float) -> Lanes:
    """The timeline's segments (Segment: start, end, role, term) as the
    page's lanes; where a lane has no segment (the process was down, or
    had not started yet) it is `down`, up to `end`."""
    lanes = Lanes()
    for node, lane in segments.items():
        out = lanes.segments.setdefault(node, [])
        for seg in lane:
            if out and seg.start > out[-1][1]:
                out.append([out[-1][1], seg.start, "down", out[-1][3]])
            out.append([seg.start, seg.end, seg.role, seg.term])
        if out and out[-1][1] < end:
            out.append([out[-1][1], end, "down", out[-1][3]])
    return lanes


def _clock(events: list[dict]) -> list[list]:
    """[t, frame] points, frames never falling: the first and the last event
    at each frame (so that a stall -- no leader, no frame -- stays flat)."""
    clock: list[list] = []
    for e in events:
        f = e["frame"]
        if f is None or (clock and f < clock[-1][1]):
            continue  # (a restarted node's first rows name the frame it had)
        if len(clock) >= 2 and clock[-1][1] == f == clock[-2][1]:
            clock[-1][0] = e["t"]
        elif not clock or f > clock[-1][1] or clock[-1][0] != e["t"]:
            clock.append([e["t"], f])
    return clock


def _as_dict(e) -> dict:
    return {"wall_time": e.wall_time, "frame": e.frame, "type": e.type, "node": e.node, "term": e.term,
            "detail": e.detail}


def _number(text) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return None if value != value else value
