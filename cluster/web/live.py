"""A running run's view: what the supervisor knows (its `view` verb: the
leader, the term, the frame, a row per node), the committed positions as
the voters' positions.csv files grow, and the events as every events.csv
grows.  `look()` is called by the server's stream about four times a
frame; each call reads only what the files gained since the last.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Awaitable, Callable

from cluster.rundir import RunDir
from cluster.web.lanes import Lanes, role_of_row
from cluster.web.tail import CsvTail

TRAIL = 30
"""Frames of trail kept per agent."""
EVENTS = 200
"""Events kept (the newest)."""
SHOWN_EVENTS = 60
"""Events sent with each state."""
EVENTS_EVERY_S = 0.2
"""How often the events files are looked at (the positions: at every look)."""
TAIL_BYTES = 1 << 18
"""How far from its end a positions.csv read for the first time is read."""

Ask = Callable[[dict], Awaitable[dict]]


class LiveView:
    live = True

    def __init__(self, run: RunDir, ask: Ask) -> None:
        self.run = run
        self.ask = ask
        self.lanes = Lanes()
        self.origin = _first_wall_time(run) or time.time()
        self._source: int | None = None  # whose positions.csv is read
        self._tail: CsvTail | None = None
        self._pending: dict[int, list[dict]] = {}  # frame -> its rows read so far
        self._frame: int | None = None  # the newest whole frame seen
        self._rows: list[dict] = []
        self._trails: dict[int, deque] = {}
        self._event_tails: dict[str, CsvTail] = {"supervisor": CsvTail(run.events_file)}
        self._events: list[dict] = []
        self._events_read = 0.0
        self._agents = 0

    async def act(self, request: dict) -> dict:
        return await self.ask(request)

    async def look(self) -> dict:
        """The state now (the API's /api/state)."""
        view = await self.ask({"verb": "view"})
        if "error" in view:
            raise ConnectionError(view["error"])
        now = time.time() - self.origin
        for r in view["rows"]:
            self.lanes.note(r["id"], now, role_of_row(r), r.get("term"))
        self._agents = len(view.get("agents") or ()) or self._agents
        self._read_positions(view)
        self._read_events()
        return {"live": True, "t": now, "frame": view["frame"], "term": view["term"], "leader": view["leader"],
                "nodes": view["rows"], "positions": self._rows, "position_frame": self._frame,
                "max_error": _max_error(self._rows), "trails": self.trails(),
                "events": self._events[-SHOWN_EVENTS:],
                "lane_tails": {str(n): lane[-1] for n, lane in self.lanes.segments.items() if lane}}

    async def timeline(self) -> dict:
        return {"live": True, "lanes": self.lanes.as_json(), "t": time.time() - self.origin}

    def trails(self) -> dict[str, list]:
        return {str(a): list(t) for a, t in self._trails.items()}

    # --- positions ------------------------------------------------------------------

    def _read_positions(self, view: dict) -> None:
        """The newest whole frame of one voter's positions.csv (a voter
        writes every agent: rafting/agent/machine.py): the leader's, or while
        none leads the lowest running voter's."""
        running = {r["id"] for r in view["rows"] if r.get("state") == "running"}
        voters = sorted(set(view.get("voters") or ()) & running)
        source = view["leader"] if view["leader"] in voters else (voters[0] if voters else None)
        if source is None:
            return
        if source != self._source:
            self._source = source
            self._tail = CsvTail(self.run.node_dir(source) / "positions.csv", last_bytes=TAIL_BYTES)
            self._pending = {}
        for r in self._tail.read():
            self._pending.setdefault(int(r["frame"]), []).append(r)
        newest = max(self._pending, default=None)
        for frame in sorted(self._pending):
            rows = self._pending[frame]
            whole = frame < newest or (self._agents and len(rows) >= self._agents)
            if not whole:
                break
            del self._pending[frame]
            if self._frame is None or frame > self._frame:
                self._take(frame, rows)

    def _take(self, frame: int, rows: list[dict]) -> None:
        self._frame = frame
        self._rows = [_position(r) for r in rows]
        for p in self._rows:
            trail = self._trails.setdefault(p["agent"], deque(maxlen=TRAIL))
            trail.append([p["x"], p["y"]])

    # --- events ----------------------------------------------------------------------

    def _read_events(self) -> None:
        """Every events.csv's new rows -- at most every EVENTS_EVERY_S (a
        hundred nodes' files are a hundred looks)."""
        now = time.monotonic()
        if now - self._events_read < EVENTS_EVERY_S:
            return
        self._events_read = now
        for n in self.run.node_ids():
            if str(n) not in self._event_tails:
                self._event_tails[str(n)] = CsvTail(self.run.node_dir(n) / "events.csv")
        fresh = []
        for source, tail in self._event_tails.items():
            fresh += [event_row(r, self.origin, source) for r in tail.read()]
        if fresh:
            self._events = sorted(self._events + fresh, key=lambda e: e["wall_time"])[-EVENTS:]


def event_row(r: dict, origin: float, source: str) -> dict:
    """One row of an events.csv as the API sends it: t in seconds since the run began."""
    wall = float(r.get("wall_time") or 0.0)
    return {"t": round(wall - origin, 6), "wall_time": wall, "frame": _int(r.get("frame")), "type": r.get("type"),
            "node": _int(r.get("node")), "term": _int(r.get("term")), "detail": r.get("detail") or "",
            "source": source}


def _position(r: dict) -> dict:
    """One agent's row: its position, goal and error, and whatever the
    dynamics model adds to positions.csv (theta for a unicycle, vx and vy
    for double integrators), which the page draws as a heading."""
    return {"agent": int(r["agent"]), **{k: _float(v) for k, v in r.items() if k not in ("frame", "agent")}}


def _max_error(rows: list[dict]) -> float | None:
    errors = [p["error"] for p in rows if p["error"] is not None]
    return max(errors) if errors else None


def _float(text) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return None if value != value else value  # NaN (an agent outside the formation): no number in JSON


def _int(text) -> int | None:
    try:
        return int(text)
    except (TypeError, ValueError):
        return None


def _first_wall_time(run: RunDir) -> float | None:
    rows = CsvTail(run.events_file).read()
    return float(rows[0]["wall_time"]) if rows else None
