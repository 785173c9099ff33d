"""The verdict on a finished run: was it safe, and do the nodes agree?

Raft's State Machine Safety (§5.4.3: no two servers apply different entries
at one index) is what lets every node integrate the swarm by itself; if it
held, every node's applied.csv agrees with every other's index by index
(term, kind and the digest of the state after applying), and so their
positions.csv files agree frame by frame.  A node agrees with itself too:
after a restart it writes a restart row (the state it starts again from)
and every entry it applies again (rafting/agent/machine.py), which must be
what it applied before -- and that state must be what any node had at that
index.  Election Safety (§5.2: at most one leader per term) is read off
every `leader` row, in the nodes' events.csv and the run's merged one; a
node writes its row before the first message it sends as leader, so a
leader killed or deposed at once is on record too.  Frame time is
replicated state, so the run's trajectory has no gaps and no frame twice.
Last, a converged run must end in the shape it ran (cluster/record/shape_check.py
for any shape but a polygon from start to end); for the regular polygon:
with every error below the tolerance, each agent lies within it of its
vertex, so its distance from the formation's centroid is within 2·tol of
the radius and each side within 2·tol of 2R·sin(π/n).

A line of a node's file that is no whole row -- a write a crash or a full
disk cut short, perhaps with a row a restart glued to it (`150,1,s150,1,
step,...`) -- is a torn record, not what the node applied: it is read as no
row (rafting/records), so it can neither disagree with another node nor
hide a real disagreement, and it is named in a note, which fails nothing.

Comparing nodes where both have a row cannot see what a node skipped, nor a
node that applied nothing at all; cluster/record/node_checks.py adds that each
node's files have no hole (but inside snapshots it installed) and that every
member running at the end applied what was committed, within a stated bound.
Nor can it see a node that crashed or hung: cluster/record/exits.py names every
node process that ended unasked (an exit code, a signal, no stop row) unless
a fault of the run's own ended it.

`check(run)` returns one `Verdict` per property, saying what was checked
and what was found; the run passes if none failed (`passed`).  The CLI
prints each as a line ("[ok]   ...", "[FAIL] ...", "[skip] ...", "[note]
..."); a scenario's judge reads them as they are.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from cluster.record import exits

from cluster.record import node_checks, replay, shape_check
from cluster.record.events import leaders_by_term
from cluster.record.run import Run
from cluster.record.trajectory import NodeView
from cluster.rundir import RunDir
from rafting.formation.polygon import vertices
from rafting.records import AppliedRow

log = logging.getLogger(__name__)

SHOWN = 5
"""Defects named one by one in a line (all are counted)."""


MARKS = {"ok": "[ok]  ", "fail": "[FAIL]", "skip": "[skip]", "note": "[note]"}


@dataclass(frozen=True)
class Verdict:
    """One property of the run: `name` says which (a short key), `ok` whether
    it held, `detail` what was checked and what was found.  A property that
    could not be judged (nothing to judge it by) is `skipped`, and fails
    nothing; nor does a `note`, which says what else was found (torn lines)."""

    name: str
    ok: bool
    detail: str
    skipped: bool = False
    note: bool = False

    @property
    def result(self) -> str:
        """"ok", "fail", "skip" or "note"."""
        return "skip" if self.skipped else "note" if self.note else "ok" if self.ok else "fail"

    @property
    def line(self) -> str:
        return f"{MARKS[self.result]} {self.detail}"


class Verdicts(list):
    """The verdicts in the order they were found, and how to add one."""

    def passed(self, name: str, detail: str) -> None:
        self.append(Verdict(name, True, detail))

    def failed(self, name: str, detail: str) -> None:
        self.append(Verdict(name, False, detail))
        log.warning("check failed: %s", detail)

    def skipped(self, name: str, detail: str) -> None:
        self.append(Verdict(name, True, detail, skipped=True))

    def noted(self, name: str, detail: str) -> None:
        self.append(Verdict(name, True, detail, note=True))


def passed(verdicts: list[Verdict]) -> bool:
    """No property failed."""
    return all(v.ok for v in verdicts)


def check(run: RunDir, expected_order: int | None = None) -> list[Verdict]:
    """Safety and consistency of a finished run.  expected_order is the polygon
    the run must end in (default: the agents left in the formation)."""
    run = Run.of(run)
    out = Verdicts()
    if run.positions is not None:
        run_view, where = run.positions, "positions.csv"
    else:
        run_view = NodeView(run.trajectory.frames)
        where = "the nodes' positions merged (no positions.csv yet)"
    _frames(out, run_view, where)
    _nodes_equal_run(out, run_view, run.views)
    _applied(out, run)
    _torn(out, run)
    node_checks.completeness(out, run)
    node_checks.liveness(out, run)
    exits.verdict(out, run)
    _one_leader_per_term(out, run)
    replay.verdict(out, run, run_view)
    s = run.settings().formation
    if s.shape == "polygon" and not shape_check.reshaped(run.events):
        _polygon(out, run, run_view, expected_order)
    else:
        shape_check.final_shape(out, shape_check.shape_that_ran(s, run.events), run_view, expected_order)
    return out


def _frames(out: Verdicts, view: NodeView, where: str) -> None:
    if not view.frames:
        out.failed("frames contiguous", f"frames in {where}: there are none")
        return
    first, last = min(view.frames), max(view.frames)
    missing = [f for f in range(first, last + 1) if f not in view.frames]
    what = f"frames {first}..{last} contiguous in {where}"
    if missing:
        out.failed("frames contiguous", f"{what}: {len(missing)} missing ({_ranges(missing)})")
    else:
        out.passed("frames contiguous", f"{what} ({last - first + 1} frames)")
    what = f"each agent once per frame in {where}"
    if view.duplicates:
        named = ", ".join(f"agent {a} at frame {f}" for f, a, _ in view.duplicates[:SHOWN])
        out.failed("each agent once per frame", f"{what}: {len(view.duplicates)} repeated row(s) ({named})")
    else:
        counts = sorted({len(agents) for agents in view.frames.values()})
        out.passed("each agent once per frame", f"{what} ({_ranges(counts)} agents per frame)")


def _nodes_equal_run(out: Verdicts, run_view: NodeView, views: dict[int, NodeView]) -> None:
    if not views:
        out.failed("node positions equal the run's", "nodes' positions.csv equal the run's: no node directories")
        return
    for node, view in views.items():
        shared = sorted(set(view.frames) & set(run_view.frames))
        bad = []
        for frame in shared:
            mine, theirs = view.frames[frame], run_view.frames[frame]
            if mine == theirs:
                continue
            partial = set(mine) < set(theirs) and all(mine[a] == theirs[a] for a in mine)
            if partial and (frame == view.last_frame or set(mine) == {node} or frame in view.torn_frames):
                continue  # its file ends part-way through its last frame, a learner's own row, or a torn line
            bad.append(frame)
        own_dupes = [d for d in view.duplicates if not d[2]]
        name = f"node {node} positions equal the run's"
        what = f"node {node}'s positions.csv equals the run's on the {len(shared)} frames they share"
        if bad:
            out.failed(name, f"{what}: {len(bad)} frame(s) differ ({_ranges(bad)})")
        elif own_dupes:
            out.failed(name, f"{what}: it wrote {len(own_dupes)} row(s) twice with different values")
        elif not shared:
            out.skipped(name, f"{what}: none shared")
        else:
            out.passed(name, what)


def _applied(out: Verdicts, run: Run) -> None:
    logs: dict[int, dict[int, tuple]] = {}
    restarts: list[tuple[int, AppliedRow]] = []
    defects = []
    for node, rows in run.applied.items():
        entries = logs[node] = {}
        again = False  # past a restart row: what it applies again is compared with what it applied before
        for row in rows:
            if row.restart:
                again = True
                restarts.append((node, row))
                continue
            value = (_text(row.term), row.kind, row.digest)
            if row.index in entries and entries[row.index] != value:
                was = entries[row.index]
                defects.append(f"node {node} applied index {row.index} twice differently (term {was[0]} {was[1]} "
                               f"{was[2]}, then term {value[0]} {value[1]} {value[2]}"
                               + (" after a restart)" if again else ")"))
            entries.setdefault(row.index, value)
    if not logs:
        out.skipped("applied entries agree", "applied.csv agree between nodes: no applied.csv found")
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
    defects += _restarted_elsewhere(restarts, logs)
    what = (f"every node's applied.csv agrees with every other's (term, kind, digest) at the same index, "
            f"and with itself after a restart ({compared} indexes held by two or more of {len(logs)} nodes; "
            f"{len(restarts)} restart(s))")
    if defects:
        out.failed("applied entries agree", f"{what}: {len(defects)} disagreement(s): " + " | ".join(defects[:SHOWN]))
    else:
        out.passed("applied entries agree", what)


def _restarted_elsewhere(restarts: list[tuple[int, AppliedRow]], logs: dict[int, dict[int, tuple]]) -> list[str]:
    """A restart row names the state the node started again from (its
    snapshot's index, and that state's digest): it must be the state any
    node's row at that index says it had after applying it."""
    defects = []
    for node, row in restarts:
        if row.index == 0:
            continue  # no snapshot: it starts from the empty swarm, which no row names
        other = sorted((n, e[row.index][2]) for n, e in logs.items()
                       if row.index in e and e[row.index][2] != row.digest)
        if other:
            n, digest = other[0]
            defects.append(f"node {node} restarted from index {row.index} with state {row.digest}, "
                           f"but node {n}'s state after index {row.index} is {digest}")
    return defects


def _torn(out: Verdicts, run: Run) -> None:
    """A note naming the torn lines of the nodes' files, if there are any."""
    torn = run.torn
    if not torn:
        return
    lines = [(n, t) for n, ts in sorted(torn.items()) for t in ts]
    named = "; ".join(f"node {n}: {t.describe()}" for n, t in lines[:SHOWN])
    out.noted("torn records", f"{len(lines)} torn line(s) in the nodes' files, read as no row -- a write cut "
              f"short (a crash, a full disk), not a disagreement: {named}" + ("; ..." if len(lines) > SHOWN else ""))


def _one_leader_per_term(out: Verdicts, run: Run) -> None:
    """Every `leader` row any node wrote -- in its own events.csv, and in the
    run's merged events.csv if there is one (rows a node's file no longer
    holds count too) -- not only the leaders in office at the end."""
    rows = [e for events in run.node_events.values() for e in events] + run.merged_events
    leaders = leaders_by_term(rows)
    two = {t: n for t, n in leaders.items() if len(n) > 1}
    what = (f"at most one leader per term, by every node's `leader` rows "
            f"({len(leaders)} term(s) with a leader)")
    if two:
        named = ", ".join(f"term {t} had leaders {n}" for t, n in sorted(two.items()))
        out.failed("one leader per term", f"{what}: {named}")
    else:
        out.passed("one leader per term", what)


def _polygon(out: Verdicts, run: Run, view: NodeView, expected_order: int | None) -> None:
    s = run.settings().formation

    def order_text(n: int) -> str:
        return f"order {n}" + (f", expected {expected_order}" if expected_order is not None else "")

    frame = shape_check.final_frame(out, "final polygon", s, view, expected_order, order_text)
    if frame is None:
        return
    rows, members, last, tol, worst = frame.rows, frame.members, frame.last, frame.tol, frame.worst
    n = len(members)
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
    what = f"final polygon at frame {last} regular, {order_text(n)}"
    if problems:
        out.failed("final polygon", f"{what}: " + "; ".join(problems))
    else:
        out.passed("final polygon", f"{what} ({shape}; max error {worst:.3g} < {tol:g})")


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


def _text(value) -> str:
    return "" if value is None else str(value)


def _num(value) -> str:
    return "none" if value is None else f"{value:.3g}"


def _nums(values) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def format_verdict(verdicts: list[Verdict]) -> str:
    """What `rafting-cluster check` prints: a line per verdict, then the sum."""
    last = "PASS: the run is safe and consistent" if passed(verdicts) else "FAIL: see the lines above"
    return "\n".join([v.line for v in verdicts] + [last]) + "\n"


def as_json(run: RunDir, verdicts: list[Verdict]) -> dict:
    """What `rafting-cluster check --json` prints."""
    return {"run": str(run.path), "ok": passed(verdicts),
            "properties": [{"result": v.result, "what": v.detail, "name": v.name} for v in verdicts]}
