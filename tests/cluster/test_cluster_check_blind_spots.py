"""Issue 17 item 9: `check` claims what it cannot see.  Each blind spot has a
test named after it that failed before the fix, and every property check
reports is shown to fail on a run doctored (or faulted) to break it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cluster.record import events as timeline
from cluster.record import report
from cluster.record.check import check, passed
from cluster.rundir import RunDir
from rafting.agent.machine import FormationMachine
from rafting.formation import FormationSettings, Swarm, init_command
from rafting.formation.commands import step_command
from rafting.raft import Entry, Snapshot, SnapshotMeta
from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, Event, read_applied, read_rows
from rafting.waiters import Waiters
from tests.cluster.synthetic import T0, build_run, write_applied, write_csv, write_events, write_positions

FRAMES = 80  # indexes 1..81: the init, then a step per frame
END = 9.0  # s: every node stops then, the supervisor's `down`
CONFIG = "voters [0, 1, 2] learners []"


def _lifecycle(node: int, *extra, stop: float | None = END, code: int = 0) -> list:
    rows = [(0.0, 0, "start", node, 0, f"pid {100 + node}"), (0.36, 0, "config", node, 1, CONFIG), *extra]
    if node == 0:
        rows.insert(1, (0.35, 0, "leader", node, 1))
    if stop is not None:
        rows.append((stop, 80, "stop", node, 1, f"exit code {code}"))
    return sorted(rows, key=lambda r: r[0])


@pytest.fixture
def run(tmp_path):
    """Three nodes that saw frames 0..80, were running until the end and
    stopped when `down` asked them to."""
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=FRAMES)
    for node in run.node_ids():
        write_events(run, node, _lifecycle(node))
    return run


def rows(run, node, name, fields):
    return [[r[f] for f in fields] for r in read_rows(run.node_dir(node) / name)]


def verdict(run, name):
    (found,) = [v for v in check(run) if v.name == name]
    return found


def test_a_clean_run_passes_with_every_new_line(run):
    verdicts = check(run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)
    assert verdict(run, "no unplanned exit").line.startswith("[ok]")


# --- 1. "applied index twice differently" could never fire ------------------------------------


def _entries(frames: int = FRAMES) -> list[Entry]:
    """The committed entries behind build_run's rows: an init, then a step per frame (term 1)."""
    settings = FormationSettings()
    swarm = Swarm(settings)
    data = [init_command(range(3), settings=settings)]
    assert swarm.apply(data[0])
    for _ in range(frames):
        data.append(swarm.next_step_command())
        assert swarm.apply(data[-1])
    return [Entry(i + 1, 1, data=d) for i, d in enumerate(data)]


def _machine(run, node: int, snapshot: Snapshot | None = None) -> FormationMachine:
    return FormationMachine(node, FormationSettings(), snapshot, run.node_dir(node), SimpleNamespace(is_voter=True),
                            Waiters())


def _other_step_at(entries: list[Entry], index: int) -> Entry:
    """A different entry at `index`: the step to the same frame, with no input."""
    swarm = Swarm(FormationSettings())
    for e in entries[:index - 1]:
        swarm.apply(e.data)
    return Entry(index, 1, data=step_command(swarm.frame + 1, swarm.epoch, np.zeros((3, 2))))


def _node_1_by_its_machine(run) -> list[Entry]:
    """Node 1's files written by the node's own state machine, as build_run wrote them."""
    expected = (run.node_dir(1) / "applied.csv").read_text()
    for name in ("applied.csv", "positions.csv"):
        (run.node_dir(1) / name).unlink()
    entries = _entries()
    machine = _machine(run, 1)
    machine.apply(entries)
    machine.close()
    assert (run.node_dir(1) / "applied.csv").read_text() == expected
    return entries


def test_applied_index_twice_differently_fires_for_a_different_entry_applied_after_a_restart(run):
    """A node that re-applies its log after a restart and applies another
    entry at index 41 than it did before (a lost tail overwritten, say).
    Its machine wrote no row at or below its last one again, so its
    applied.csv still held the old row, and check passed the run."""
    entries = _node_1_by_its_machine(run)
    again = _machine(run, 1)  # a restart, without a snapshot: the log is applied again from index 1
    again.apply(entries[:40] + [_other_step_at(entries, 41)])
    again.close()
    found = verdict(run, "applied entries agree")
    assert not found.ok, found.line
    assert "node 1 applied index 41 twice differently" in found.detail and "after a restart" in found.detail


def test_a_restart_that_applies_the_same_entries_again_passes(run):
    entries = _node_1_by_its_machine(run)
    snap = Swarm(FormationSettings())
    for e in entries[:30]:
        snap.apply(e.data)
    again = _machine(run, 1, Snapshot(SnapshotMeta(30, 1), snap.snapshot()))  # from its snapshot of index 30
    again.apply(entries[30:])
    again.close()
    written = read_applied(run.node_dir(1) / "applied.csv")
    marker = written[81]
    assert marker.restart and (marker.index, marker.term, marker.digest) == (30, 1, written[29].digest)
    assert [r.index for r in written[82:]] == list(range(31, 82))
    verdicts = check(run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)
    assert "1 restart(s)" in verdict(run, "applied entries agree").detail


def test_a_restart_from_a_state_no_node_had_fails(run):
    entries = _node_1_by_its_machine(run)
    wrong = Swarm(FormationSettings())
    for e in entries[:29]:
        wrong.apply(e.data)
    again = _machine(run, 1, Snapshot(SnapshotMeta(30, 1), wrong.snapshot()))  # index 30's name, index 29's state
    again.close()
    found = verdict(run, "applied entries agree")
    assert not found.ok and "node 1 restarted from index 30 with state" in found.detail, found.line


def test_a_restart_row_beyond_the_last_row_is_a_hole_unless_a_snapshot_was_installed(run):
    applied = rows(run, 2, "applied.csv", APPLIED_FIELDS)
    write_applied(run, 2, applied[:40] + [["60", "1", "restart", applied[59][3]]] + applied[60:])
    found = verdict(run, "no index missing")
    assert not found.ok and "node 2: 1 hole(s), indexes 41-60" in found.detail, found.line
    install = (5.0, 59, "snapshot", 2, 1, "installed from the leader at index 60")
    write_events(run, 2, _lifecycle(2, install))
    assert verdict(run, "no index missing").ok


# --- 2. liveness let a crashed or hung node pass as "not running at the end" ---------------------


CRASHES = {
    # A stop row with a failure's exit code, and the supervisor's exit row.
    "exited 4 mid-run": (dict(stop=3.0, code=4),
                         [(3.01, 25, "exit", 2, None, "exit status 4: disk full: No space left on device")],
                         "node 2 exited with code 4 (disk full: No space left on device) at 3.0 s"),
    "exited 5 mid-run": (dict(stop=3.0, code=5), [(3.01, 25, "exit", 2, None, "exit status 5")],
                         "node 2 exited with code 5 at 3.0 s"),
    # Hung: no stop row; the supervisor's SIGTERM at `down` did nothing, its SIGKILL did.
    "hung": (dict(stop=None), [(END + 5, 80, "exit", 2, None, "killed by SIGKILL (stopped by the supervisor)")],
             "node 2 killed by SIGKILL without a stop row: it did not stop when asked"),
    # Died of a signal nobody recorded, and no supervisor saw it (a testbed run, say).
    "gone without a word": (dict(stop=None), [], "node 2 never reached its stop row (started at 0.0 s)"),
}


@pytest.mark.parametrize("story", CRASHES)
def test_liveness_names_a_node_that_exited_non_zero_or_never_reached_its_stop(run, story):
    """Node 2 applied ten entries, then crashed or hung; no fault of the
    run's touched it.  It passed as "not running at the end"."""
    lifecycle, supervisor, named = CRASHES[story]
    write_applied(run, 2, rows(run, 2, "applied.csv", APPLIED_FIELDS)[:10])
    write_events(run, 2, _lifecycle(2, **lifecycle))
    write_events(run, None, supervisor)
    verdicts = check(run)
    assert not passed(verdicts)
    found = verdict(run, "no unplanned exit")
    assert not found.ok and named in found.detail, found.line
    assert "no fault of the run's" in verdict(run, "members caught up").detail


def test_a_node_that_crashed_is_named_even_if_it_was_back_by_the_end(run):
    events = _lifecycle(2, stop=3.0, code=4) + [(4.0, 30, "start", 2, 1, "pid 300"), (END, 80, "stop", 2, 1,
                                                                                        "exit code 0")]
    write_events(run, 2, events)
    found = verdict(run, "no unplanned exit")
    assert not found.ok and "node 2 exited with code 4 at 3.0 s" in found.detail, found.line


def test_a_node_still_running_when_check_is_asked_is_not_named(run, monkeypatch):
    """`check` of a run not yet down: node 2's process runs, so it has no stop row yet."""
    write_events(run, 2, _lifecycle(2, stop=None))
    monkeypatch.setattr(RunDir, "node_pid", lambda self, node: 4242 if node == 2 else None)
    found = verdict(run, "no unplanned exit")
    assert found.ok and "1 still running, not judged: [2]" in found.detail, found.line


@pytest.mark.parametrize("stop, supervisor", [
    (None, [(3.0, 25, "simulate failure", 2, 1, "SIGKILL"), (3.01, 25, "exit", 2, None, "killed by SIGKILL")]),
    # A kill -9 from a shell, as cluster/supervisor/watch.py records it.
    (None, [(3.01, 25, "simulate failure", 2, None, "killed by SIGKILL, not by the supervisor"),
            (3.01, 25, "exit", 2, None, "killed by SIGKILL")]),
    # Killed, restarted, and killed again before it wrote its start row.
    (None, [(1.0, 9, "simulate failure", 2, 1, "SIGKILL"), (1.01, 9, "exit", 2, None, "killed by SIGKILL"),
            (2.0, 15, "simulate recovery", 2, None, "restarted"), (2.01, 15, "simulate failure", 2, None, "SIGKILL"),
            (2.02, 15, "exit", 2, None, "killed by SIGKILL")]),
    # Stopped, then started again as `down` came: its SIGTERM came before its handler was set.
    (1.0, [(8.9, 79, "simulate recovery", 2, None, "restarted"),
           (END, 80, "exit", 2, None, "killed by SIGTERM (stopped by the supervisor)")]),
])
def test_a_node_the_runs_own_faults_ended_is_not_named(run, stop, supervisor):
    write_applied(run, 2, rows(run, 2, "applied.csv", APPLIED_FIELDS)[:10])
    write_events(run, 2, _lifecycle(2, stop=stop))
    write_events(run, None, supervisor)
    verdicts = check(run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)


# --- 3. isolations were no faults, and erased the partition before them ---------------------------


def _row(kind: str, detail: str, node: int | None = None) -> Event:
    return Event(T0, None, kind, node, "", None, detail)


@pytest.mark.parametrize("kind, node, detail, cut", [
    # cluster/supervisor/faults.py today
    ("partition", None, "[0, 1] cut off from [2, 3, 4]; in-process: the nodes drop messages across the cut",
     [{0, 1}, {2, 3, 4}]),
    ("partition", None, "[0] cut off from [1, 2]; network: 0 on rafting-br0 | 1,2 on rafting-br1", [{0}, {1, 2}]),
    ("partition", 2, "node 2 isolated; in-process: node 2 and the others drop each other's messages", [{2}]),
    ("partition", 2, "node 2 isolated; network: link rafting-p2 down, node 2 (10.77.0.3) cut off", [{2}]),
    # the wording of one model of who hears whom (the partition issue's cluster/supervisor/reach.py)
    ("partition", None, "[0, 1] | [2, 3, 4]", [{0, 1}, {2, 3, 4}]),
    ("partition", None, "[0] | [1] | [2, 3]; in-process", [{0}, {1}, {2, 3}]),
    ("isolate", 2, "[2] | [0, 1, 3, 4]", [{2}, {0, 1, 3, 4}]),
    ("isolate", 2, "node 2 isolated: [2] | [0, 1]", [{2}, {0, 1}]),
    ("isolate", 2, "isolated", [{2}]),
    ("heal", None, "in-process: the nodes stop dropping messages", []),
    ("heal", None, "network: every port up on rafting-br0", []),
    # not a cut, or words it does not know
    ("simulate failure", 2, "SIGKILL", None),
    ("partition", None, "something new", None),
])
def test_the_fault_regex_reads_partition_and_isolate_rows_alike(kind, node, detail, cut):
    """`node 2 isolated; ...` gave no groups: an isolation was no fault, and
    one after a partition erased it.  One reader now, tested on each text."""
    got = timeline.network_cut(_row(kind, detail, node))
    assert (None if got is None else [set(g) for g in got]) == cut


def _behind(run, node: int = 2) -> None:
    write_applied(run, node, rows(run, node, "applied.csv", APPLIED_FIELDS)[:40])


def test_an_unhealed_isolation_is_a_fault_that_holds_its_node_back(run):
    _behind(run)
    write_events(run, None, [(2.0, 20, "partition", 2, None, "node 2 isolated; in-process: node 2 and the "
                                                              "others drop each other's messages")])
    found = verdict(run, "members caught up")
    assert found.ok and "2 partitioned off at the end" in found.detail, found.line


def test_an_isolate_after_a_partition_replaces_it_and_does_not_erase_it(run):
    """Node 2 is cut off by a partition, then isolated: still cut off at
    the end -- the isolation erased the partition, and node 2 was judged."""
    _behind(run)
    write_events(run, None, [(2.0, 20, "partition", None, None, "[2] cut off from [0, 1]; in-process: ..."),
                             (2.5, 22, "partition", 2, None, "node 2 isolated; in-process: ...")])
    found = verdict(run, "members caught up")
    assert found.ok and "2 partitioned off at the end" in found.detail, found.line


def test_a_partition_after_an_isolation_gives_the_isolated_node_its_peers_back(run):
    """`isolate 2` then `partition 0`: node 2 is back with node 1 (the
    majority) long before the end, so it is judged -- and it is behind."""
    _behind(run)
    write_events(run, None, [(1.0, 10, "partition", 2, None, "node 2 isolated; in-process: ..."),
                             (1.5, 12, "partition", None, None, "[0] | [1, 2]")])
    found = verdict(run, "members caught up")
    assert not found.ok and "node 2 applied index 40" in found.detail, found.line


def test_a_late_isolation_does_not_excuse_the_side_that_commits(run):
    """Isolating node 2 three seconds before the end gives nodes 0 and 1
    nothing back: node 1 is still judged, and it is behind."""
    _behind(run, 1)
    write_events(run, None, [(6.0, 60, "partition", 2, None, "node 2 isolated; in-process: ...")])
    found = verdict(run, "members caught up")
    assert not found.ok and "node 1 applied index 40" in found.detail, found.line


def test_a_cut_with_no_majority_side_holds_everyone_back(run):
    _behind(run)
    write_events(run, None, [(2.0, 20, "partition", None, None, "[0] | [1] | [2]")])
    found = verdict(run, "members caught up")
    assert found.ok and "judged none" in found.detail, found.line


# --- 4. one leader per term was judged from the leaders still in office when observed --------------


def test_one_leader_per_term_is_judged_from_the_merged_events_too(run):
    """A `leader` row the run's merged events.csv holds counts, though the
    node's own file no longer does (the merge keeps every writer's rows)."""
    write_events(run, 1, _lifecycle(1, (4.7, 35, "candidate", 1, 2), (4.75, 35, "leader", 1, 2)))
    report.finish(run)
    assert verdict(run, "one leader per term").ok
    merged = list(read_rows(run.events_file))
    merged.append({**merged[-1], "type": "leader", "node": "2", "term": "2", "detail": ""})
    write_csv(run.events_file, tuple(merged[0]), [tuple(r.values()) for r in merged])
    found = verdict(run, "one leader per term")
    assert not found.ok and "term 2 had leaders [1, 2]" in found.detail, found.line


# --- one doctored or faulted run per property -----------------------------------------------------


def _gap(run):
    for node in run.node_ids():
        write_positions(run, node, [r for r in rows(run, node, "positions.csv", POSITION_FIELDS)
                                    if r[0] not in ("40", "41")])
    report.committed_trajectory(run)


def _agent_twice(run):
    report.committed_trajectory(run)
    lines = [[r[f] for f in POSITION_FIELDS] for r in read_rows(run.positions_file)]
    lines.insert(10, lines[9])
    write_csv(run.positions_file, POSITION_FIELDS, lines)


def _position_differs(run):
    lines = rows(run, 2, "positions.csv", POSITION_FIELDS)
    lines[50 * 3][3] = "0.25"
    write_positions(run, 2, lines)
    report.committed_trajectory(run)


def _reapplied_differently(run):
    entries = _node_1_by_its_machine(run)
    again = _machine(run, 1)
    again.apply(entries[:40] + [_other_step_at(entries, 41)])
    again.close()


def _index_missing(run):
    write_applied(run, 1, [r for r in rows(run, 1, "applied.csv", APPLIED_FIELDS) if r[0] != "30"])


def _frame_missing(run):
    write_positions(run, 2, [r for r in rows(run, 2, "positions.csv", POSITION_FIELDS) if r[0] != "44"])


def _left_behind(run):
    write_applied(run, 2, [])


def _crashed(run):
    write_events(run, 2, _lifecycle(2, stop=3.0, code=5))


def _two_leaders(run):
    write_events(run, 1, _lifecycle(1, (0.4, 0, "leader", 1, 1)))


def _off_polygon(run):
    for node in run.node_ids():
        lines = rows(run, node, "positions.csv", POSITION_FIELDS)
        lines[-3][2] = repr(float(lines[-3][2]) + 0.2)
        write_positions(run, node, lines)


def _bent(run):
    # Every node agrees on a frame the law would not have made: agent 1 nudged
    # by 1e-12 at frame 30 and carried on from there (the later frames are
    # its steps again). Only a replay of the model can see it.
    for node in run.node_ids():
        lines = rows(run, node, "positions.csv", POSITION_FIELDS)
        for line in lines:
            if line[0] == "30" and line[1] == "1":
                line[2] = repr(float(line[2]) + 1e-12)
        write_positions(run, node, lines)


DOCTORED = {
    "frames contiguous": _gap,
    "each agent once per frame": _agent_twice,
    "node 2 positions equal the run's": _position_differs,
    "applied entries agree": _reapplied_differently,
    "no index missing": _index_missing,
    "no frame missing": _frame_missing,
    "members caught up": _left_behind,
    "no unplanned exit": _crashed,
    "one leader per term": _two_leaders,
    "final polygon": _off_polygon,
    "trajectory replay": _bent,
}


def test_every_property_check_reports_has_a_doctored_run_here(run):
    named = {v.name for v in check(run)} - {"node 0 positions equal the run's", "node 1 positions equal the run's"}
    assert named == set(DOCTORED)


@pytest.mark.parametrize("name", DOCTORED)
def test_check_flags_a_run_doctored_to_break_each_property(run, name):
    DOCTORED[name](run)
    verdicts = check(run)
    assert not passed(verdicts)
    (found,) = [v for v in verdicts if v.name == name]
    assert found.result == "fail", "\n".join(v.line for v in verdicts)
