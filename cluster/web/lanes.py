"""Each node's role over time, as the page's lanes draw it: per node a list
of segments `[t0, t1, role, term]`, t in seconds since the run began.

A live view notes every node's row at each look (`Lanes.note`); a replay
takes them from the timeline figure's reading of the run's events
(cluster/record/raft_timeline.py, through cluster/web/replay.py).  The roles are
Raft's (follower, pre-candidate, candidate, leader), `learner` for a
non-voting member, and what the process is: `down` (exited), `paused`
(SIGSTOP), `left`, `silent` (running, no answer).
"""

from __future__ import annotations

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
