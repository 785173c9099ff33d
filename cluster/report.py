"""A run's record: one timeline of events, one committed trajectory, one summary.

Every process of a run writes what it saw to its own append-only CSV files
(rafting/records.py), stamped with wall-clock unix time (wall_time), so the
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

Every node applies the same committed entries to the same integrator, so any
two nodes' positions.csv agree bit for bit on the frames they share (floats
are written as repr, which round-trips exactly).  The run's trajectory is the
union of the nodes' views, frame by frame, taken from the node holding the
most rows of that frame (the lowest id on ties); every inequality found on
the way is kept as a disagreement, never hidden.

Moving the supervisor's events.csv aside is a rename, so a supervisor still
appending to it keeps writing into supervisor-events.csv, and the next merge
picks those rows up.

Failover (DESIGN targets: SIGKILL the leader -> next committed frame).  For
each `simulate failure` of the node that led at that moment (the last
`leader` row before it, not followed by that node's `stepdown`):
`to_leader_s` is exact, the time from the injection to the next `leader`
row.  The nodes stamp no time on frames, so the next committed frame -- one
past the frame the new leader held when elected -- is dated by the first
later row of any file whose frame shows it applied (an upper bound,
`to_next_frame_bound_s`), and `to_next_frame_s` interpolates back from that
row at the run's frame rate, never earlier than the election.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from cluster.rundir import RunDir
from rafting.records import EVENT_FIELDS, POSITION_FIELDS, read_rows

log = logging.getLogger(__name__)

SUPERVISOR_EVENTS = "supervisor-events.csv"
"""The supervisor's own rows, kept aside so that merging can be repeated."""

TOLERANCE = 0.02
"""Converged: every error below this fraction of the polygon's radius."""

MAX_LISTED = 20
"""Disagreements listed one by one in summary.json (all are counted)."""

FAULT_TYPES = ("simulate failure", "simulate recovery", "failure", "recovery")
"""Rows about another process, whose node column the paper prints as its address."""

VALUE_FIELDS = POSITION_FIELDS[2:]  # x, y, goal_x, goal_y, error


# --- events ------------------------------------------------------------------------


@dataclass(frozen=True)
class Event:
    """One row of an events.csv; `source` is the node whose file it came from
    (None: the supervisor's)."""

    wall_time: float
    frame: int | None
    type: str
    node: int | None
    address: str
    term: int | None
    detail: str
    source: int | None = None

    def row(self, origin: float) -> tuple:
        """The CSV row, time_s counted from `origin` (the run's first row)."""
        blank = lambda v: "" if v is None else v  # noqa: E731
        return (f"{self.wall_time - origin:.6f}", f"{self.wall_time:.6f}", blank(self.frame), self.type, blank(self.node), self.address,
                blank(self.term), self.detail)


def read_events(path: Path, source: int | None = None) -> list[Event]:
    """The complete rows of one events.csv (rows without a readable time are
    skipped).  Files written before wall_time existed carried Unix time in time_s."""
    if not Path(path).is_file():
        return []
    out = []
    for r in read_rows(path):
        t = as_float(r.get("wall_time")) if "wall_time" in r else as_float(r.get("time_s"))
        if t is None:
            log.warning("%s: skipping a row without a time: %r", path, r)
            continue
        out.append(Event(t, as_int(r.get("frame")), r.get("type") or "", as_int(r.get("node")), r.get("address") or "",
                         as_int(r.get("term")), r.get("detail") or "", source))
    return out


def supervisor_events_file(run: RunDir) -> Path:
    return run.path / SUPERVISOR_EVENTS


def collect_events(run: RunDir) -> list[Event]:
    """The merged timeline, in memory (nothing is written): the supervisor's
    rows and every node's, time-ordered, repeats removed (module docstring)."""
    kept = supervisor_events_file(run)
    events = read_events(kept if kept.exists() else run.events_file)
    for node in run.node_ids():
        events += read_events(run.node_dir(node) / "events.csv", node)
    # Stable sort: at equal times the supervisor's rows first, then by node id.
    events.sort(key=lambda e: e.wall_time)
    return _dedupe(events)


def merge_events(run: RunDir) -> list[Event]:
    """Merge into run.events_file (replacing the supervisor-only file, which is
    first moved to supervisor-events.csv, so merging again gives the same file)."""
    kept = supervisor_events_file(run)
    if not kept.exists():
        if run.events_file.exists():
            os.replace(run.events_file, kept)
        else:
            _write_csv(kept, EVENT_FIELDS, [])
    events = collect_events(run)
    origin = events[0].wall_time if events else 0.0
    _write_csv(run.events_file, EVENT_FIELDS, (e.row(origin) for e in events))
    log.info("merged %d events into %s", len(events), run.events_file)
    return events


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


ROUTINE_TYPES = frozenset({"start", "stop", "first-append"})  # left out of the table unless asked for


def events_table(run: RunDir, latex: bool = False, everything: bool = False) -> str:
    """The timeline printed like the paper's Table III: type, node, term, frame,
    and the time since the first row (s).  Fault rows add the node's address,
    as the paper names nodes by theirs."""
    events = collect_events(run)
    t0 = events[0].wall_time if events else 0.0
    header = ("type", "node", "term", "frame", "time_s")
    rows = []
    for e in events:
        if e.type in ROUTINE_TYPES and not everything:
            continue
        who = f"{_text(e.node)} ({e.address})" if e.type in FAULT_TYPES and e.address else _text(e.node)
        rows.append((e.type, who, _text(e.term), _text(e.frame), f"{e.wall_time - t0:.3f}"))
    right = (False, False, True, True, True)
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


# --- the trajectory ----------------------------------------------------------------

Values = tuple[str, ...]  # x, y, goal_x, goal_y, error exactly as written


@dataclass
class NodeView:
    """One positions.csv read back: frame -> agent -> values."""

    frames: dict[int, dict[int, Values]] = field(default_factory=dict)
    duplicates: list[tuple[int, int, bool]] = field(default_factory=list)  # (frame, agent, same values) seen again
    unreadable: int = 0

    @property
    def last_frame(self) -> int | None:
        return max(self.frames) if self.frames else None


def read_positions(path: Path) -> NodeView:
    view = NodeView()
    if not Path(path).is_file():
        return view
    for r in read_rows(path):
        frame, agent = as_int(r.get("frame")), as_int(r.get("agent"))
        if frame is None or agent is None:
            view.unreadable += 1
            continue
        values = tuple(r.get(f) or "" for f in VALUE_FIELDS)
        agents = view.frames.setdefault(frame, {})
        if agent in agents:
            view.duplicates.append((frame, agent, agents[agent] == values))
            continue
        agents[agent] = values
    return view


def node_views(run: RunDir) -> dict[int, NodeView]:
    return {n: read_positions(run.node_dir(n) / "positions.csv") for n in run.node_ids()}


@dataclass
class Trajectory:
    """The run's positions.csv: `frames` frame -> agent -> values, `source`
    frame -> the node it was taken from, `disagreements` between nodes."""

    frames: dict[int, dict[int, Values]]
    source: dict[int, int]
    disagreements: list[dict]

    def rows(self) -> list[tuple]:
        return [(f, a) + self.frames[f][a] for f in sorted(self.frames) for a in sorted(self.frames[f])]


def committed_trajectory(run: RunDir, write: bool = True, views: dict[int, NodeView] | None = None) -> Trajectory:
    """Union of the nodes' own views, frame by frame, written to run.positions_file."""
    views = node_views(run) if views is None else views
    frames: dict[int, dict[int, Values]] = {}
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
    traj = Trajectory(frames, source, disagreements)
    if disagreements:
        log.warning("%d disagreement(s) between the nodes' positions", len(disagreements))
    if write:
        _write_csv(run.positions_file, POSITION_FIELDS, traj.rows())
        log.info("wrote %d frames to %s", len(frames), run.positions_file)
    return traj


def _compare(frame: int, node: int, rows: dict[int, Values], other: int, view: NodeView) -> list[dict]:
    theirs = view.frames[frame]
    out = []
    for agent in sorted(set(rows) | set(theirs)):
        mine, yours = rows.get(agent), theirs.get(agent)
        if mine == yours:
            continue
        if yours is None and frame == view.last_frame:
            continue  # that node's file ends in the middle of this frame (killed while writing)
        if yours is None and set(theirs) == {other}:
            continue  # a learner writes its own agent's row alone
        what = ("agent missing" if yours is None or mine is None else
                "differs in " + ", ".join(f for f, a, b in zip(VALUE_FIELDS, mine, yours) if a != b))
        out.append({"frame": frame, "agent": agent, "node": node, "other": other, "what": what,
                    "values": list(mine) if mine else None, "other_values": list(yours) if yours else None})
    return out


def load_trajectory(run: RunDir) -> Trajectory:
    """The run's positions.csv if it has one, else the nodes' views merged in memory."""
    if run.positions_file.is_file():
        view = read_positions(run.positions_file)
        return Trajectory(view.frames, {}, [])
    return committed_trajectory(run, write=False)


def final_state(traj: Trajectory) -> tuple[int | None, dict[int, tuple[float, ...]]]:
    """The last frame and its agents' (x, y, goal_x, goal_y, error) as floats."""
    if not traj.frames:
        return None, {}
    last = max(traj.frames)
    return last, {a: tuple(as_float(v, math.nan) for v in vals) for a, vals in sorted(traj.frames[last].items())}


def max_error(agents: dict[int, Values]) -> float | None:
    """Largest finite error of a frame (agents outside the formation have NaN)."""
    errors = [e for e in (as_float(v[4], math.nan) for v in agents.values()) if math.isfinite(e)]
    return max(errors) if errors else None


# --- the summary -------------------------------------------------------------------


def summary(run: RunDir, write: bool = True, events: list[Event] | None = None,
            trajectory: Trajectory | None = None) -> dict:
    """What the run showed, written to run.summary_file (summary.json):

    run, law, control, agents (configured), radius, tolerance (TOLERANCE·radius);
    converged (the last frame's largest error below tolerance), final_max_error,
    frame_of_convergence (from it on every error stays below tolerance; null if
    not converged), first_frame, frames (how many), last_frame; elections (terms with
    a leader), leaders ({term: [nodes]}), terms_with_two_leaders; failovers (one
    per kill of the leader: node, term, wall_time, frame, detail, new_leader,
    new_term, to_leader_s, next_frame, to_next_frame_s, to_next_frame_bound_s,
    evidence) and failover_median_s ({to_leader, to_next_frame});
    commit_latency_ms ({count, p50, p90, p99, ...} or null); frames_per_second,
    wall_time_s; polygon_order (agents with finite goals at the end),
    final_agents, final_formation; event_counts ({type: n}); disagreements
    (how many) and disagreement_list (the first MAX_LISTED).
    Agents outside the formation (NaN goal and error) are left out of every error.
    """
    settings = run.settings()
    formation = settings.formation
    events = collect_events(run) if events is None else events
    traj = committed_trajectory(run, write=False) if trajectory is None else trajectory
    tol = TOLERANCE * formation.radius

    last, final = final_state(traj)
    in_formation = [a for a, v in final.items() if math.isfinite(v[2]) and math.isfinite(v[3])]
    final_error = max_error(traj.frames[last]) if last is not None else None
    converged = final_error is not None and final_error < tol
    leaders = leaders_by_term(events)
    rate, wall = frame_rate(events)
    fails = failovers(events, traj, rate)

    out = {
        "run": str(run.path.resolve()),  # absolute, however the run was started
        "law": formation.law,
        "control": formation.control,
        "agents": settings.cluster.agents,
        "radius": formation.radius,
        "tolerance": tol,
        "converged": converged,
        "final_max_error": final_error,
        "frame_of_convergence": convergence_frame(traj, tol) if converged else None,
        "first_frame": min(traj.frames) if traj.frames else None,
        "frames": len(traj.frames),
        "last_frame": last,
        "elections": len(leaders),
        "leaders": {str(t): nodes for t, nodes in leaders.items()},
        "terms_with_two_leaders": [t for t, nodes in leaders.items() if len(nodes) > 1],
        "failovers": fails,
        "failover_median_s": {key: _median(f[f"{key}_s"] for f in fails) for key in ("to_leader", "to_next_frame")},
        "commit_latency_ms": commit_latency(run),
        "frames_per_second": rate,
        "wall_time_s": wall,
        "polygon_order": len(in_formation),
        "final_agents": list(final),
        "final_formation": in_formation,
        "event_counts": _counts(e.type for e in events),
        "disagreements": len(traj.disagreements),
        "disagreement_list": traj.disagreements[:MAX_LISTED],
    }
    if write:
        _write_text(run.summary_file, json.dumps(_finite(out), indent=2, allow_nan=False) + "\n")
        log.info("wrote %s", run.summary_file)
    return out


def finish(run: RunDir) -> dict:
    """Everything a finished run leaves: merged events.csv, positions.csv, summary.json."""
    events = merge_events(run)
    traj = committed_trajectory(run)
    return summary(run, events=events, trajectory=traj)


def convergence_frame(traj: Trajectory, tol: float) -> int | None:
    """The first frame from which on every (finite) error stays below tol."""
    found = None
    for frame in sorted(traj.frames, reverse=True):
        worst = max_error(traj.frames[frame])
        if worst is None or not worst < tol:
            break
        found = frame
    return found


def frame_rate(events: list[Event]) -> tuple[float | None, float | None]:
    """Frames per second between the first and the last row that names a frame
    (a node's start, at frame 0, to its stop at the last frame), and that wall time."""
    stamped = [(e.wall_time, e.frame) for e in events if e.frame is not None]
    if len(stamped) < 2:
        return None, None
    (t0, f0), (t1, f1) = min(stamped), max(stamped)
    wall = t1 - t0
    if wall <= 0 or f1 <= f0:
        return None, wall if wall > 0 else None
    return (f1 - f0) / wall, wall


def failovers(events: list[Event], traj: Trajectory, rate: float | None) -> list[dict]:
    """One entry per injected failure of the leader (module docstring: how it is timed)."""
    out = []
    leader: int | None = None
    term = -1
    for i, e in enumerate(events):
        if e.type == "leader" and e.term is not None and e.term >= term:
            leader, term = (e.node if e.node is not None else e.source), e.term
        elif e.type == "stepdown" and e.node == leader:
            leader = None
        elif e.type == "simulate failure" and e.node is not None and e.node == leader:
            out.append(_failover(e, term, events[i + 1:], traj, rate))
            leader = None
    return out


def _failover(kill: Event, term: int, later: list[Event], traj: Trajectory, rate: float | None) -> dict:
    entry = {"node": kill.node, "term": term, "wall_time": kill.wall_time, "frame": kill.frame, "detail": kill.detail,
             "new_leader": None, "new_term": None, "to_leader_s": None,
             "next_frame": None, "to_next_frame_s": None, "to_next_frame_bound_s": None, "evidence": None}
    elected = next((e for e in later if e.type == "leader"), None)
    if elected is None:
        return entry
    entry.update(new_leader=elected.node if elected.node is not None else elected.source, new_term=elected.term,
                 to_leader_s=elected.wall_time - kill.wall_time)
    if elected.frame is None:
        return entry
    nxt = elected.frame + 1
    if nxt not in traj.frames:
        return entry
    entry["next_frame"] = nxt
    seen = next((e for e in later if e.wall_time >= elected.wall_time and e.frame is not None and e.frame >= nxt), None)
    if seen is None:
        return entry
    bound = seen.wall_time - kill.wall_time
    estimate = bound - ((seen.frame - nxt) / rate if rate else 0.0)
    entry.update(to_next_frame_bound_s=bound, to_next_frame_s=max(estimate, entry["to_leader_s"]),
                 evidence=f"{seen.type} by {'supervisor' if seen.source is None else f'node {seen.source}'} "
                          f"at frame {seen.frame}")
    return entry


def commit_latency(run: RunDir) -> dict | None:
    """Commit latency percentiles from nodes/<id>/latency.json or status.json (or
    the run's status.json), when a node left one: samples ({"samples_ms": [...]})
    are pooled; otherwise the summary ({"count", "p50", "p99"}) of most samples."""
    found: dict[str, dict] = {}
    for node in run.node_ids():
        for name in ("latency.json", "status.json"):
            data = _read_json(run.node_dir(node) / name)
            lat = _latency_of(data)
            if lat:
                found[str(node)] = lat
                break
    statuses = _read_json(run.path / "status.json")
    if isinstance(statuses, list):
        for s in statuses:
            lat = _latency_of(s)
            if isinstance(s, dict) and lat and str(s.get("id")) not in found:
                found[str(s.get("id"))] = lat
    if not found:
        return None
    samples = sorted(x for lat in found.values() for x in lat.get("samples_ms", ()))
    if samples:
        pick = lambda q: samples[min(len(samples) - 1, int(len(samples) * q))]  # noqa: E731
        return {"count": len(samples), "p50": statistics.median(samples), "p90": pick(0.9), "p99": pick(0.99),
                "per_node": {n: {k: v for k, v in lat.items() if k != "samples_ms"} for n, lat in found.items()}}
    node, best = max(found.items(), key=lambda kv: kv[1].get("count", 0))
    return {"count": best.get("count"), "p50": best.get("p50"), "p90": best.get("p90"), "p99": best.get("p99"),
            "from_node": int(node) if node.isdigit() else node, "per_node": found}


def _latency_of(data) -> dict | None:
    if not isinstance(data, dict):
        return None
    if isinstance(data.get("latency_ms"), dict):
        data = data["latency_ms"]
    out = {}
    if isinstance(data.get("samples_ms"), list):
        out["samples_ms"] = [float(x) for x in data["samples_ms"] if as_float(x) is not None]
        out["count"] = len(out["samples_ms"])
    for key in ("count", "p50", "p90", "p99"):
        if isinstance(data.get(key), (int, float)) and key not in out:
            out[key] = data[key]
    return out if ("p50" in out or out.get("samples_ms")) else None


# --- small helpers -------------------------------------------------------------------


def as_int(value) -> int | None:
    try:
        return int(value) if value not in (None, "") else None
    except (TypeError, ValueError):
        return None


def as_float(value, default=None):
    try:
        return float(value) if value not in (None, "") else default
    except (TypeError, ValueError):
        return default


def _median(values: Iterable) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _text(value) -> str:
    return "" if value is None else str(value)


def _counts(items: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        out[item] = out.get(item, 0) + 1
    return out


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _finite(value):
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _write_csv(path: Path, columns: tuple[str, ...], rows: Iterable[Iterable]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(rows)
    _write_text(path, buf.getvalue())


def _write_text(path: Path, text: str) -> None:
    """Whole or not at all: a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


__all__ = [
    "Event", "NodeView", "Trajectory", "collect_events", "commit_latency", "committed_trajectory",
    "convergence_frame", "events_table", "failovers", "finish", "frame_rate", "leaders_by_term",
    "load_trajectory", "merge_events", "read_events", "read_positions", "summary",
]
