"""Each node's role over time, as the page's lanes draw it: per node a list
of segments `[t0, t1, role, term]`, t in seconds since the run began.

A live view notes every node's row at each look (`Lanes.note`); a replay
rebuilds the lanes from the run's events (`from_events`).  The roles are
Raft's (follower, pre-candidate, candidate, leader), `learner` for a
non-voting member, and what the process is: `down` (exited), `paused`
(SIGSTOP), `left`, `silent` (running, no answer).
"""

from __future__ import annotations

from typing import Iterable

from rafting.records import Event

RAFT_ROLES = ("follower", "pre-candidate", "candidate", "leader")
ROLES = RAFT_ROLES + ("learner", "down", "paused", "left", "silent")
KEEP = 2000
"""Segments kept per node in a live view (older ones are dropped)."""


class Lanes:
    def __init__(self) -> None:
        self.segments: dict[int, list[list]] = {}

    def note(self, node: int, t: float, role: str, term: int | None) -> None:
        lane = self.segments.setdefault(node, [])
        if lane and lane[-1][2] == role and lane[-1][3] == term:
            lane[-1][1] = t
            return
        if lane:
            lane[-1][1] = t
        lane.append([t, t, role, term])
        if len(lane) > KEEP:
            del lane[: len(lane) - KEEP]

    def close(self, t: float) -> None:
        """Every lane's last segment reaches `t`."""
        for lane in self.segments.values():
            if lane and lane[-1][1] < t:
                lane[-1][1] = t

    def at(self, node: int, t: float) -> tuple[str, int | None] | None:
        """The (role, term) of `node` at time `t`, if its lane reaches it."""
        found = None
        for t0, _t1, role, term in self.segments.get(node, ()):
            if t0 > t:
                break
            found = (role, term)
        return found

    def as_json(self) -> dict[str, list[list]]:
        return {str(n): lane for n, lane in sorted(self.segments.items())}


def role_of_row(row: dict) -> str:
    """The lane role of one row of `status --json`."""
    state = row.get("state")
    if state in ("left", "exited"):
        return "left" if state == "left" else "down"
    if state == "stopped":
        return "paused"
    role = row.get("role")
    if not role:
        return "silent"
    if role == "follower" and row.get("membership") == "learner":
        return "learner"
    return role


def from_events(events: Iterable[Event], nodes: Iterable[int], voters: int, origin: float) -> Lanes:
    """The lanes of a finished run, from its merged events: a `candidate`
    or `leader` row (or any row named for a role) moves its node into that
    role and term, a new leader sends the others of a lower role back to
    following, `stepdown` is following again, `exit` is down, a SIGSTOP
    fault paused, a restart or SIGCONT following."""
    lanes = Lanes()
    for n in nodes:
        lanes.note(n, 0.0, "follower" if n < voters else "learner", None)
    for e in events:
        t, n = e.wall_time - origin, e.node
        if n is None:
            continue
        kind = e.type
        if kind in RAFT_ROLES:
            lanes.note(n, t, kind, e.term)
            if kind == "leader":  # the others follow it (a learner stays one), in its term
                for other, lane in lanes.segments.items():
                    if other != n and lane and lane[-1][2] in RAFT_ROLES + ("learner",):
                        lanes.note(other, t, "learner" if lane[-1][2] == "learner" else "follower", e.term)
        elif kind == "stepdown":
            lanes.note(n, t, "follower", e.term)
        elif kind == "exit" or (kind == "simulate failure" and e.detail in ("SIGKILL", "SIGTERM", "SIGINT")):
            lanes.note(n, t, "down", _last_term(lanes, n))
        elif kind == "simulate failure" and e.detail == "SIGSTOP":
            lanes.note(n, t, "paused", _last_term(lanes, n))
        elif kind in ("simulate recovery", "start", "join"):
            lanes.note(n, t, "follower" if n < voters else "learner", _last_term(lanes, n))
        elif kind == "leave":
            lanes.note(n, t, "left", _last_term(lanes, n))
    return lanes


def _last_term(lanes: Lanes, node: int) -> int | None:
    lane = lanes.segments.get(node)
    return lane[-1][3] if lane else None
