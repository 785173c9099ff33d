"""cluster/record/node_checks.py: what comparing nodes cannot see -- a hole in one
node's files, a live member left behind -- is flagged; what real runs do
(snapshot installs, kills at the end, leaves, late restarts) is not."""

from __future__ import annotations

import pytest

from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, read_rows
from tests.cluster.synthetic import build_run, line, printed, write_applied, write_events, write_positions

END = 9.0  # s: every node stops then, the supervisor's `down`
CONFIG = "voters [0, 1, 2] learners []"


def _lifecycle(node: int, *extra, start: float = 0.0, stop: float | None = END, config: str = CONFIG) -> list:
    rows = [(start, 0, "start", node, 0, f"pid {100 + node}"), (start + 0.36, 0, "config", node, 1, config), *extra]
    if node == 0:
        rows.insert(1, (start + 0.35, 0, "leader", node, 1))
    if stop is not None:
        rows.append((stop, 80, "stop", node, 1, "exit code 0"))
    return rows


@pytest.fixture
def run(tmp_path):
    """Three nodes that all saw frames 0..80 (indexes 1..81) and were all
    running until the end."""
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    for node in run.node_ids():
        write_events(run, node, _lifecycle(node))
    return run


def rows(run, node, name, fields):
    return [[r[f] for f in fields] for r in read_rows(run.node_dir(node) / name)]



def test_a_clean_run_with_every_node_running_at_the_end_passes(run):
    ok, lines = printed(run)
    assert ok, "\n".join(lines)
    assert "judged [0, 1, 2]" in line(lines, "applied what was committed")


def test_an_index_missing_from_one_nodes_applied_csv_fails(run):
    write_applied(run, 1, [r for r in rows(run, 1, "applied.csv", APPLIED_FIELDS) if r[0] != "30"])
    ok, lines = printed(run)
    found = line(lines, "index missing")
    assert not ok and found.startswith("[FAIL]") and "node 1: 1 hole(s), index 30" in found, found


def test_a_frame_missing_from_one_nodes_positions_csv_fails(run):
    """The run's trajectory still has the frame (from the other nodes), and
    the frames node 2 does have all agree: only node 2's file is short."""
    write_positions(run, 2, [r for r in rows(run, 2, "positions.csv", POSITION_FIELDS) if r[0] != "44"])
    ok, lines = printed(run)
    found = line(lines, "frame missing")
    assert not ok and found.startswith("[FAIL]") and "node 2: 1 hole(s), frame 44" in found, found
    assert line(lines, "node 2's positions.csv equals").startswith("[ok]")  # what the old check saw


def test_a_member_that_applied_nothing_while_running_to_the_end_fails(run):
    write_applied(run, 2, [])
    write_positions(run, 2, [])
    ok, lines = printed(run)
    found = line(lines, "applied what was committed")
    assert not ok and found.startswith("[FAIL]"), found
    assert "node 2 applied index 0, commit index 81" in found


def test_a_member_left_behind_by_more_than_the_bound_fails_and_within_it_passes(run):
    applied = rows(run, 1, "applied.csv", APPLIED_FIELDS)
    # 81 entries in 9 s: the bound is 2 s x 9/s + 10 = 28 entries.
    write_applied(run, 1, applied[:81 - 28])
    assert printed(run)[0], "\n".join(printed(run)[1])
    write_applied(run, 1, applied[:81 - 29])
    ok, lines = printed(run)
    assert not ok and "node 1 applied index 52, commit index 81" in line(lines, "applied what was committed")


def test_a_snapshot_installed_from_the_leader_may_skip_indexes_and_frames(run):
    """Node 2 was behind a compacted log: it applied up to index 20 (frame
    19), then installed the leader's snapshot through index 60 (frame 59)."""
    applied = rows(run, 2, "applied.csv", APPLIED_FIELDS)
    write_applied(run, 2, applied[:20] + applied[60:])
    positions = rows(run, 2, "positions.csv", POSITION_FIELDS)
    write_positions(run, 2, [r for r in positions if not 19 < int(r[0]) <= 59])
    install = (5.0, 59, "snapshot", 2, 1, "installed from the leader at index 60")
    write_events(run, 2, _lifecycle(2, install))
    ok, lines = printed(run)
    assert ok, "\n".join(lines)
    # The same holes without the install are a defect.
    write_events(run, 2, _lifecycle(2))
    ok, lines = printed(run)
    assert not ok and "node 2: 1 hole(s), indexes 21-60" in line(lines, "index missing")
    assert "node 2: 1 hole(s), frames 20-59" in line(lines, "frame missing")


@pytest.mark.parametrize("story, exempt", [
    ("killed", "2 not running at the end: killed by the run's faults (SIGKILL)"),
    ("stopped early", "2 not running at the end"),
    ("left", "2 left"),
    ("restarted late", "2 (re)started or resumed"),
])
def test_nodes_that_cannot_have_caught_up_are_not_judged(run, story, exempt):
    write_applied(run, 2, rows(run, 2, "applied.csv", APPLIED_FIELDS)[:10])
    write_positions(run, 2, [r for r in rows(run, 2, "positions.csv", POSITION_FIELDS) if int(r[0]) < 9])
    if story == "killed":  # by the run's schedule: its supervisor's rows say so
        write_events(run, 2, _lifecycle(2, stop=None))
        write_events(run, None, [(1.2, 9, "simulate failure", 2, 1, "SIGKILL"),
                                 (1.21, 9, "exit", 2, None, "killed by SIGKILL")])
    elif story == "stopped early":
        write_events(run, 2, _lifecycle(2, stop=3.0))
    elif story == "left":
        for node in (0, 1):
            write_events(run, node, _lifecycle(node, (3.0, 20, "config", node, 1, "voters [0, 1] learners []")))
    else:
        write_events(run, 2, _lifecycle(2, stop=6.9) + [(7.0, 70, "start", 2, 1, "pid 300"),
                                                         (END, 80, "stop", 2, 1, "")])
    ok, lines = printed(run)
    assert ok, "\n".join(lines)
    assert exempt in line(lines, "applied what was committed")


def test_a_learner_is_a_member_too(run):
    for node in run.node_ids():
        write_events(run, node, _lifecycle(node, config="voters [0, 1] learners [2]"))
    write_applied(run, 2, rows(run, 2, "applied.csv", APPLIED_FIELDS)[:5])
    ok, lines = printed(run)
    assert not ok and "node 2 applied index 5" in line(lines, "applied what was committed")


@pytest.mark.parametrize("faults, exempt", [
    ([(2.0, 20, "simulate failure", 2, None, "SIGSTOP"), (END, 80, "exit", 2, None, "exit status 0")], "2 paused at the end"),
    ([(2.0, 20, "partition", None, None, "[2] cut off from [0, 1]")], "2 partitioned off at the end"),
])
def test_a_node_the_runs_own_faults_hold_back_at_the_end_is_not_judged(run, faults, exempt):
    write_applied(run, 2, rows(run, 2, "applied.csv", APPLIED_FIELDS)[:40])
    write_events(run, None, faults)
    ok, lines = printed(run)
    assert ok, "\n".join(lines)
    assert exempt in line(lines, "applied what was committed")
    write_events(run, None, faults + [(2.5, 22, "simulate recovery" if "SIGSTOP" in str(faults) else "heal",
                                       2, None, "SIGCONT")])
    assert not printed(run)[0]  # resumed or healed 6.5 s before the end, and still 41 entries behind
