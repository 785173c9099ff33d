"""Per-node checks of a finished run: no hole in what a node wrote, and no
live member left behind.

Completeness.  A node applies committed entries in index order, each once
(§5.3, §5.4.3), and writes one applied.csv row per entry and one
positions.csv frame per frame that advanced its integrator; a restart
appends where its files end.  So each file runs without a gap from its first
row to its last -- except where the node installed a snapshot from the
leader (§7): the state machine then jumps to the snapshot's last index and
frame, and the entries and frames inside it are never applied one by one.
The node records each install in its events.csv ("snapshot", "installed
from the leader at index N", at the snapshot's frame), and exactly those
jumps are allowed: a gap must end at N (next row N + 1), or at that frame --
or stand where a torn line does (a write a crash or a full disk cut short,
which a restart glued a row to before files were repaired on open): what it
swallowed is a record lost, not an entry skipped, and check notes it.  A
restart row of applied.csv (rafting/records) says the node starts again
from the state at its index M, so the file may step back there (the node
re-applies what it had applied), and runs on from M + 1; a restart from
beyond the last row is a hole unless the node installed a snapshot of M.
Comparing nodes only where both have a frame (as check.py's other lines do)
cannot see a frame or an index a node silently skipped; this does.

Liveness.  A run can be safe and still wrong: a follower that never catches
up (a lost log tail nobody repairs) applies nothing, disagrees with nobody,
and passes every safety line.  So every member of the final configuration
(voters and learners) that was running at the end of the run must have
applied all of what was committed, within this bound:

    applied >= commit - (LAG_S x the run's mean commit rate + LAG_ENTRIES)

where commit is the highest index any node applied (a leader applies what
it commits in the same Ready) and the rate is commit / the run's length --
about LAG_S seconds of the run's progress, plus slack for the entries in
flight when the nodes were stopped.  Exempt, each named in the line: a node
that was not running at the end (killed by the run's faults, stopped more
than END_WINDOW_S before the last node stopped, or ended unasked -- which
cluster/record/exits.py's own line names as a failure), one that left the
configuration, and one not settled for SETTLE_S before it stopped (started,
resumed after SIGSTOP, or given back the side that commits by a partition,
an isolation or a heal so recently that it may still be catching up), and
one the run's own faults held back at the end (paused, or outside the side
of the last partition or isolation, never healed, that holds a majority of
the voters).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from cluster.record import exits
from cluster.record.events import NETWORK_TYPES, network_cut
from cluster.record.run import Run
from rafting.records import Event

LAG_S = 2.0
LAG_ENTRIES = 10
END_WINDOW_S = 3.0
SETTLE_S = 5.0
SHOWN = 5

_INSTALLED = re.compile(r"installed from the leader at index (\d+)")
_CONFIG = re.compile(r"voters \[([\d, ]*)\] learners \[([\d, ]*)\]")


@dataclass
class _Node:
    id: int
    applied: list[int]  # indexes, in file order
    frames: list[int]  # distinct frames, in file order
    events: list[Event]
    torn_applied: set[int]  # where applied.csv's torn lines stand: how many of `applied` come before each
    torn_frames: set[int]  # ... and positions.csv's, in `frames`
    restarts: set[int]  # where applied.csv's restart rows stand in `applied` (their index is there too)

    @property
    def installs(self) -> list[tuple[int, int | None]]:
        """(index, frame) of each snapshot installed from the leader."""
        out = []
        for e in self.events:
            m = _INSTALLED.search(e.detail) if e.type == "snapshot" else None
            if m:
                out.append((int(m.group(1)), e.frame))
        return out


def read_nodes(run: Run) -> dict[int, _Node]:
    torn = run.torn
    return {n: _Node(n, [row.index for row in run.applied.get(n, [])], run.views[n].sequence, run.node_events[n],
                     {t.after for t in torn.get(n, []) if t.path.name == "applied.csv"}, run.views[n].torn_at,
                     {i for i, row in enumerate(run.applied.get(n, [])) if row.restart})
            for n in run.node_ids()}


def _holes(values: list[int], jumps: set[int], torn_at: set[int] | frozenset[int] = frozenset(),
           restarts: set[int] | frozenset[int] = frozenset()) -> list[tuple[int, int]]:
    """(after, before) for each place where `values` does not step by one,
    unless it lands right after one of `jumps` (a snapshot's last index or
    frame that lies beyond the value before), or a torn line stands there
    (`torn_at`: how many values come before it).  At a restart (`restarts`:
    the positions of restart rows, whose value is the index the node starts
    again from) the values may step back, or stay; forward only to a
    snapshot it installed (a hole names the indexes up to the restart's)."""
    holes = []
    for i, (a, b) in enumerate(zip(values, values[1:])):
        if i + 1 in restarts:
            if b <= a or b in jumps or i + 1 in torn_at:
                continue
            holes.append((a, b + 1))
            continue
        if b == a + 1:
            continue
        if b > a + 1 and ((b - 1) in jumps or i + 1 in torn_at):
            continue
        holes.append((a, b))
    return holes


def _describe(holes: list[tuple[int, int]], what: str) -> str:
    def one(a: int, b: int) -> str:
        if b <= a:
            return f"{b} after {a}"
        return f"{a + 1}" if b == a + 2 else f"{a + 1}-{b - 1}"
    text = ", ".join(one(a, b) for a, b in holes[:SHOWN])
    plural = len(holes) > 1 or "-" in text or "after" in text
    return f"{what + ('es' if what.endswith('x') else 's') if plural else what} {text}" + (
        ", ..." if len(holes) > SHOWN else "")


def completeness(out, run: Run) -> None:
    nodes = read_nodes(run)
    for file, attr, unit in (("applied.csv", "applied", "index"), ("positions.csv", "frames", "frame")):
        name = f"no {unit} missing"
        bad, checked = [], 0
        for node in nodes.values():
            values = getattr(node, attr)
            if not values:
                continue
            checked += 1
            jumps = {i if attr == "applied" else f for i, f in node.installs if (f if attr == "frames" else i) is not None}
            if attr == "applied":
                holes = _holes(values, jumps, node.torn_applied, node.restarts)
            else:
                holes = _holes(values, jumps, node.torn_frames)
            if holes:
                bad.append(f"node {node.id}: {len(holes)} hole(s), {_describe(holes, unit)}")
        what = (f"no {unit} missing in any node's {file}, first row to last, but inside snapshots installed "
                f"from the leader or at a torn line ({checked} node(s))")
        if bad:
            out.failed(name, f"{what}: " + "; ".join(bad[:SHOWN]))
        elif not checked:
            out.skipped(name, f"{what}: no {file} found")
        else:
            out.passed(name, what)


def _final_config(run: Run, nodes: dict[int, _Node]) -> tuple[set[int], set[int]] | None:
    """(voters, members) of the last configuration any node reported, else
    those the run started with."""
    configs = sorted((e.wall_time, e.detail) for n in nodes.values() for e in n.events if e.type == "config")
    for _, detail in reversed(configs):
        m = _CONFIG.search(detail)
        if m:
            voters, learners = ({int(x) for x in part.replace(",", " ").split()} for part in m.groups())
            return voters, voters | learners
    try:
        cluster = run.settings().cluster
    except Exception:
        return None
    return set(range(cluster.voting_set())), set(range(cluster.agents))


def liveness(out, run: Run) -> None:
    nodes = read_nodes(run)
    with_rows = [n for n in nodes.values() if n.applied]
    stops = {n.id: n.events[-1].wall_time for n in nodes.values() if n.events and n.events[-1].type == "stop"}
    what = "every member running at the end applied what was committed"
    if not with_rows or not stops:
        out.skipped("members caught up", f"{what}: no node's applied.csv and stop event to judge by")
        return
    commit = max(max(n.applied) for n in with_rows)
    starts = [e.wall_time for n in nodes.values() for e in n.events if e.type == "start"]
    end = max(stops.values())
    length = max(end - min(starts, default=end), 1.0)
    bound = int(LAG_S * commit / length) + LAG_ENTRIES
    config = _final_config(run, nodes)
    members = config[1] if config is not None else None
    cuts = _cut_off(run, config, set(nodes))
    settled = _settle_points(run, nodes, cuts)
    hindered = _hindered_at_end(run, cuts)
    stories = exits.processes(run)
    behind, judged, exempt = [], [], []
    for n in sorted(nodes.values(), key=lambda n: n.id):
        if members is not None and n.id not in members:
            exempt.append(f"{n.id} left")
            continue
        if n.id not in stops or stops[n.id] < end - END_WINDOW_S:
            how = exits.last_end(stories.get(n.id, []))
            exempt.append(f"{n.id} not running at the end" + (f": {how}" if how else ""))
            continue
        if n.id in hindered:
            exempt.append(f"{n.id} {hindered[n.id]} at the end")
            continue
        since = max([t for t in settled.get(n.id, []) if t <= stops[n.id]], default=None)
        if since is None or stops[n.id] - since < SETTLE_S:
            exempt.append(f"{n.id} (re)started or resumed under {SETTLE_S:g} s before the end")
            continue
        applied = max(n.applied, default=0)
        judged.append(n.id)
        if applied < commit - bound:
            behind.append(f"node {n.id} applied index {applied}, commit index {commit}")
    text = (f"{what} (within {bound} entries: {LAG_S:g} s at the run's {commit / length:.1f} entries/s "
            f"+ {LAG_ENTRIES}; commit index {commit}; judged {judged or 'none'}"
            + (f"; exempt: {', '.join(exempt)}" if exempt else "") + ")")
    if behind:
        out.failed("members caught up", f"{what}: left behind: " + "; ".join(behind) + f" (bound {bound} entries)")
    else:
        out.passed("members caught up", text)


def _cut_off(run: Run, config: tuple[set[int], set[int]] | None, nodes: set[int]) -> list[tuple[float, set[int], str]]:
    """After each of the supervisor's partition, isolate and heal rows (in
    time order): when, the nodes cut off from the side that holds a majority
    of the voters (every node, if no side does: nothing commits), and why
    ("partitioned off"; every node if the row is one this cannot read)."""
    voters, members = config if config is not None else (nodes, nodes)
    everyone = nodes | members
    out = []
    rows = (e for e in run.supervisor_events if e.source is None and e.type in NETWORK_TYPES)
    for e in sorted(rows, key=lambda e: e.wall_time):
        cut = network_cut(e)
        if cut is None:
            out.append((e.wall_time, set(everyone), f"under a network fault check cannot read ({e.detail!r})"))
            continue
        sides = [set(g) for g in cut] + [everyone.difference(*cut)]
        electing = [side for side in sides if len(side & voters) > len(voters) / 2]
        out.append((e.wall_time, everyone - (electing[0] if electing else set()), "partitioned off"))
    return out


def _hindered_at_end(run: Run, cuts: list[tuple[float, set[int], str]]) -> dict[int, str]:
    """Nodes the run's own faults kept from catching up at its end: paused
    (SIGSTOP never followed by SIGCONT; the supervisor's final SIGCONT comes
    with the SIGTERM that stops it), or cut off by the last partition or
    isolation, never healed (`_cut_off`)."""
    out: dict[int, str] = {}
    state: dict[int, str] = {}
    for e in sorted((e for e in run.supervisor_events if e.source is None), key=lambda e: e.wall_time):
        if e.type == "simulate failure" and e.node is not None:
            state[e.node] = "paused" if "SIGSTOP" in e.detail else "down"
        elif e.type == "simulate recovery" and e.node is not None:
            state.pop(e.node, None)
    for node, what in state.items():
        if what == "paused":
            out[node] = "paused"
    if cuts:
        _, off, why = cuts[-1]
        for node in off:
            out.setdefault(node, why)
    return out


def _settle_points(run: Run, nodes: dict[int, _Node],
                   cuts: list[tuple[float, set[int], str]]) -> dict[int, list[float]]:
    """When each node last began to run unhindered: its starts, its resumes
    after SIGSTOP, and each partition, isolation or heal that gave it back
    the side that commits (each replaces the cut before it)."""
    points: dict[int, list[float]] = {n: [e.wall_time for e in node.events if e.type == "start"]
                                      for n, node in nodes.items()}
    for e in run.supervisor_events:
        if e.type == "simulate recovery" and e.node in points and "SIGCONT" in e.detail:
            points[e.node].append(e.wall_time)
    off: set[int] = set()
    for at, now_off, _ in cuts:
        for back in off - now_off:
            points.setdefault(back, []).append(at)
        off = now_off
    for node in nodes.values():  # a node's own record of a heal or a partition ending
        for e in node.events:
            if e.type == "heal":
                points[node.id].append(e.wall_time)
    return points
