"""The verdict on a finished run: was it safe, and do the nodes agree?

Raft's State Machine Safety (§5.4.3: no two servers apply different entries
at one index) is what lets every node integrate the swarm by itself; if it
held, every node's applied.csv agrees with every other's index by index
(term, kind and the digest of the state after applying), and so their
positions.csv files agree frame by frame.  Election Safety (§5.2: at most
one leader per term) is read off the nodes' `leader` rows.  Frame time is
replicated state, so the run's trajectory has no gaps and no frame twice.
Last, a converged run must end in the regular polygon it was asked for:
with every error below the tolerance, each agent lies within it of its
vertex, so its distance from the formation's centroid is within 2·tol of
the radius and each side within 2·tol of 2R·sin(π/n).

Comparing nodes where both have a row cannot see what a node skipped, nor a
node that applied nothing at all; cluster/node_checks.py adds that each
node's files have no hole (but inside snapshots it installed) and that every
member running at the end applied what was committed, within a stated bound.

`check(run)` returns (ok, lines): one line per property, saying what was
checked and what was found; ok is False if any line failed.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from cluster import node_checks, report
from cluster.rundir import RunDir
from rafting.formation.polygon import vertices
from rafting.records import read_rows

log = logging.getLogger(__name__)

SHOWN = 5
"""Defects named one by one in a line (all are counted)."""


class _Lines:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.ok = True

    def passed(self, text: str) -> None:
        self.lines.append(f"[ok]   {text}")

    def failed(self, text: str) -> None:
        self.ok = False
        self.lines.append(f"[FAIL] {text}")
        log.warning("check failed: %s", text)

    def skipped(self, text: str) -> None:
        self.lines.append(f"[skip] {text}")


def check(run: RunDir, expected_order: int | None = None) -> tuple[bool, list[str]]:
    """Safety and consistency of a finished run.  expected_order is the polygon
    the run must end in (default: the agents left in the formation)."""
    out = _Lines()
    views = report.node_views(run)
    if run.positions_file.is_file():
        run_view = report.read_positions(run.positions_file)
        where = "positions.csv"
    else:
        traj = report.committed_trajectory(run, write=False, views=views)
        run_view = report.NodeView(traj.frames)
        where = "the nodes' positions merged (no positions.csv yet)"
    _frames(out, run_view, where)
    _nodes_equal_run(out, run_view, views)
    _applied(out, run)
    nodes = node_checks.read_nodes(run)
    node_checks.completeness(out, run, nodes)
    node_checks.liveness(out, run, nodes)
    _one_leader_per_term(out, run)
    _polygon(out, run, run_view, expected_order)
    return out.ok, out.lines


def _frames(out: _Lines, view: report.NodeView, where: str) -> None:
    if not view.frames:
        out.failed(f"frames in {where}: there are none")
        return
    first, last = min(view.frames), max(view.frames)
    missing = [f for f in range(first, last + 1) if f not in view.frames]
    if missing:
        out.failed(f"frames {first}..{last} contiguous in {where}: {len(missing)} missing ({_ranges(missing)})")
    else:
        out.passed(f"frames {first}..{last} contiguous in {where} ({last - first + 1} frames)")
    if view.duplicates:
        named = ", ".join(f"agent {a} at frame {f}" for f, a, _ in view.duplicates[:SHOWN])
        out.failed(f"each agent once per frame in {where}: {len(view.duplicates)} repeated row(s) ({named})")
    else:
        counts = sorted({len(agents) for agents in view.frames.values()})
        out.passed(f"each agent once per frame in {where} ({_ranges(counts)} agents per frame)")


def _nodes_equal_run(out: _Lines, run_view: report.NodeView, views: dict[int, report.NodeView]) -> None:
    if not views:
        out.failed("nodes' positions.csv equal the run's: no node directories")
        return
    for node, view in views.items():
        shared = sorted(set(view.frames) & set(run_view.frames))
        bad = []
        for frame in shared:
            mine, theirs = view.frames[frame], run_view.frames[frame]
            if mine == theirs:
                continue
            partial = set(mine) < set(theirs) and all(mine[a] == theirs[a] for a in mine)
            if partial and (frame == view.last_frame or set(mine) == {node}):
                continue  # its file ends part-way through its last frame, or a learner's own row
            bad.append(frame)
        own_dupes = [d for d in view.duplicates if not d[2]]
        what = f"node {node}'s positions.csv equals the run's on the {len(shared)} frames they share"
        if bad:
            out.failed(f"{what}: {len(bad)} frame(s) differ ({_ranges(bad)})")
        elif own_dupes:
            out.failed(f"{what}: it wrote {len(own_dupes)} row(s) twice with different values")
        elif not shared:
            out.skipped(f"{what}: none shared")
        else:
            out.passed(what)


def _applied(out: _Lines, run: RunDir) -> None:
    logs: dict[int, dict[int, tuple[str, str, str]]] = {}
    defects = []
    for node in run.node_ids():
        path = run.node_dir(node) / "applied.csv"
        if not path.is_file():
            continue
        entries = logs[node] = {}
        for r in read_rows(path):
            index = report.as_int(r.get("index"))
            if index is None:
                continue
            value = (r.get("term") or "", r.get("kind") or "", r.get("digest") or "")
            if index in entries and entries[index] != value:
                defects.append(f"node {node} applied index {index} twice differently")
            entries.setdefault(index, value)
    if not logs:
        out.skipped("applied.csv agree between nodes: no applied.csv found")
        return
    indexes = sorted({i for entries in logs.values() for i in entries})
    compared = 0
    for index in indexes:
        holders = {n: e[index] for n, e in logs.items() if index in e}
        if len(holders) < 2:
            continue
        compared += 1
        if len(set(holders.values())) > 1:
            seen = "; ".join(f"node {n}: term {v[0]} {v[1]} {v[2]}" for n, v in sorted(holders.items()))
            defects.append(f"index {index} ({seen})")
    what = (f"every node's applied.csv agrees with every other's (term, kind, digest) at the same index "
            f"({compared} indexes held by two or more of {len(logs)} nodes)")
    if defects:
        out.failed(f"{what}: {len(defects)} disagreement(s): " + " | ".join(defects[:SHOWN]))
    else:
        out.passed(what)


def _one_leader_per_term(out: _Lines, run: RunDir) -> None:
    events = []
    for node in run.node_ids():
        events += report.read_events(run.node_dir(node) / "events.csv", node)
    leaders = report.leaders_by_term(events)
    two = {t: n for t, n in leaders.items() if len(n) > 1}
    what = f"at most one leader per term ({len(leaders)} term(s) with a leader)"
    if two:
        out.failed(f"{what}: " + ", ".join(f"term {t} had leaders {n}" for t, n in sorted(two.items())))
    else:
        out.passed(what)


def _polygon(out: _Lines, run: RunDir, view: report.NodeView, expected_order: int | None) -> None:
    if not view.frames:
        out.skipped("final polygon: no frames")
        return
    s = run.settings().formation
    tol = report.TOLERANCE * s.radius
    last = max(view.frames)
    rows = {a: [report.as_float(v, math.nan) for v in vals] for a, vals in sorted(view.frames[last].items())}
    members = [a for a, v in rows.items() if math.isfinite(v[2]) and math.isfinite(v[3])]
    n = len(members)
    worst = report.max_error(view.frames[last])
    order_text = f"order {n}" + (f", expected {expected_order}" if expected_order is not None else "")
    if expected_order is not None and n != expected_order:
        out.failed(f"final polygon at frame {last}: {n} agents in the formation, expected {expected_order}")
        return
    if worst is None or not worst < tol:
        out.skipped(f"final polygon at frame {last} ({order_text}): not converged "
                    f"(max error {_num(worst)} >= tolerance {tol:g})")
        return
    x = np.array([rows[a][:2] for a in members])
    goals = np.array([rows[a][2:4] for a in members])
    problems = []
    if s.law == "goal":
        star = vertices(n, s.radius, s.center)
        off = float(np.max(np.abs(goals - star)))
        if off > 1e-9:
            problems.append(f"goals are {off:.3g} off the polygon's vertices")
    if n >= 2:
        centroid = x.mean(axis=0)
        radii = np.linalg.norm(x - centroid, axis=1)
        order = np.argsort(np.arctan2(x[:, 1] - centroid[1], x[:, 0] - centroid[0]))
        ring = x[order]
        sides = np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)
        if n == 2:
            sides = sides[:1]
        side = 2 * s.radius * math.sin(math.pi / n)
        r_off, s_off = float(np.max(np.abs(radii - s.radius))), float(np.max(np.abs(sides - side)))
        if r_off > 2 * tol:
            problems.append(f"circumradius off by {r_off:.3g} (radii {_nums(radii)}, want {s.radius:g})")
        if s_off > 2 * tol:
            problems.append(f"sides off by {s_off:.3g} (sides {_nums(sides)}, want {side:.4g})")
        shape = f"radius {s.radius:g} within {r_off:.2g}, sides {side:.4g} within {s_off:.2g}"
    else:
        shape = "a single agent at its goal"
    what = f"final polygon at frame {last} regular, {order_text}"
    if problems:
        out.failed(f"{what}: " + "; ".join(problems))
    else:
        out.passed(f"{what} ({shape}; max error {worst:.3g} < {tol:g})")


def _ranges(values: list[int]) -> str:
    """[1, 2, 3, 7] -> "1-3, 7" (at most a few ranges)."""
    spans: list[list[int]] = []
    for v in values:
        if spans and v == spans[-1][1] + 1:
            spans[-1][1] = v
        else:
            spans.append([v, v])
    text = [f"{a}" if a == b else f"{a}-{b}" for a, b in spans[:SHOWN]]
    return ", ".join(text) + (", ..." if len(spans) > SHOWN else "")


def _num(value) -> str:
    return "none" if value is None else f"{value:.3g}"


def _nums(values) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def format_verdict(ok: bool, lines: list[str]) -> str:
    """What `rafting-cluster check` prints."""
    return "\n".join(lines + ["PASS: the run is safe and consistent" if ok else "FAIL: see the lines above"]) + "\n"
