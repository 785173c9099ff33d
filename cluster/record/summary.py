"""A run's summary.json: what the run showed, in numbers.

Convergence is read off the committed trajectory (cluster/record/trajectory.py),
elections and failovers off the merged timeline (cluster/record/events.py), commit
latency off what the nodes said of themselves at the end (status.json).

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

import json
import logging
import math
import statistics
from pathlib import Path
from typing import Iterable

from cluster.record.shape_check import shape_that_ran
from cluster.record.events import leaders_by_term
from cluster.record.run import Run
from cluster.rundir import RunDir
from cluster.record.trajectory import TOLERANCE, Trajectory, convergence_frame, final_state, in_formation, max_error
from rafting.records import Event, as_float, write_whole

log = logging.getLogger(__name__)

MAX_LISTED = 20
"""Disagreements listed one by one in summary.json (all are counted)."""


def summary(run: RunDir, write: bool = True) -> dict:
    """What the run showed, written to run.summary_file (summary.json):

    run, law, shape (configured), final_shape (after the run's reshapes), dynamics,
    control, agents (configured), radius, tolerance (TOLERANCE·radius);
    converged (the last frame's largest error below tolerance), final_max_error,
    frame_of_convergence (from it on every error stays below tolerance; null if
    not converged), first_frame, frames (how many), last_frame; elections (terms with
    a leader), leaders ({term: [nodes]}), terms_with_two_leaders; failovers (one
    per kill of the leader: node, term, wall_time, frame, detail, new_leader,
    new_term, to_leader_s, next_frame, to_next_frame_s, to_next_frame_bound_s,
    evidence) and failover_median_s ({to_leader, to_next_frame});
    commit_latency_ms ({count, p50, p90, p99, ...} or null); frames_per_second,
    framing_s, startup_s and wall_time_s (`framing`); polygon_order (agents with finite goals at the end),
    final_agents, final_formation; event_counts ({type: n}); disagreements
    (how many) and disagreement_list (the first MAX_LISTED).
    Agents outside the formation (NaN goal and error) are left out of every error.
    """
    run = Run.of(run)
    settings = run.settings()
    formation = settings.formation
    events, traj = run.events, run.trajectory
    tol = TOLERANCE * formation.radius

    last, final = final_state(traj)
    members = [a for a, v in final.items() if in_formation(v)]
    final_error = max_error(traj.frames[last]) if last is not None else None
    converged = final_error is not None and final_error < tol
    leaders = leaders_by_term(events)
    timing = framing(events)
    rate = timing["frames_per_second"]
    fails = failovers(events, traj, rate)

    out = {
        "run": str(run.path.resolve()),  # absolute, however the run was started
        "law": formation.law,
        "shape": formation.shape,
        "final_shape": shape_that_ran(formation, events).shape,  # after the run's reshapes
        "dynamics": formation.dynamics,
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
        **timing,
        "polygon_order": len(members),
        "final_agents": list(final),
        "final_formation": members,
        "event_counts": _counts(e.type for e in events),
        "disagreements": len(traj.disagreements),
        "disagreement_list": traj.disagreements[:MAX_LISTED],
    }
    if write:
        write_whole(run.summary_file, json.dumps(finite(out), indent=2, allow_nan=False) + "\n")
        log.info("wrote %s", run.summary_file)
    return out


def framing(events: list[Event]) -> dict[str, float | None]:
    """When the run framed, read off its rows:

    frames_per_second  the framing rate: frames from the first committed
                       frame to the last, over their time -- the first is the
                       earliest `first-frame` row (the first frame a node
                       applied), the last the earliest row at the run's last
                       frame (a node's `last-frame` when the run had a frame
                       limit); null without a `first-frame` row (a run
                       recorded before nodes wrote them), as is every figure
                       below that needs it
    framing_s          that time
    startup_s          from `up` (the supervisor's `up` row, else the run's
                       first row) to the first committed frame
    wall_time_s        from the run's first row to its last

    scripts/bench_scale.py times frames the same way, from outside (node 0's
    positions.csv), and the README and BENCHMARKS.md use these definitions."""
    out: dict[str, float | None] = dict(frames_per_second=None, framing_s=None, startup_s=None, wall_time_s=None)
    if not events:
        return out
    began = min(e.wall_time for e in events)
    out["wall_time_s"] = max(e.wall_time for e in events) - began
    up = min((e.wall_time for e in events if e.type == "up" and e.source is None), default=began)
    first = min(((e.wall_time, e.frame) for e in events if e.type == "first-frame" and e.frame is not None),
                default=None)
    if first is None:
        return out
    t0, f0 = first
    out["startup_s"] = t0 - up
    f1 = max(e.frame for e in events if e.frame is not None)
    t1 = min(e.wall_time for e in events if e.frame == f1)
    if t1 > t0 and f1 > f0:
        out["framing_s"] = t1 - t0
        out["frames_per_second"] = (f1 - f0) / (t1 - t0)
    return out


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


def _median(values: Iterable) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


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


def finite(value):
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value
