"""The run's report (cluster/record/report.py, made by events.py, trajectory.py and summary.py): the merged timeline, the committed trajectory, the summary, the table."""

from __future__ import annotations

import json
import math

import pytest

from cluster.record import report
from rafting.records import POSITION_FIELDS, read_rows
from tests.cluster.synthetic import T0, build_run, failover_events, write_events, write_positions


@pytest.fixture
def run(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    failover_events(run)
    return run


def kinds(events):
    return [(e.type, e.node, e.source) for e in events]


# --- merge --------------------------------------------------------------------------


def test_merge_moves_the_supervisors_rows_aside_and_is_idempotent(run):
    supervisor = run.events_file.read_text()
    first = report.merge_events(run)
    assert (run.path / report.SUPERVISOR_EVENTS).read_text() == supervisor
    merged = run.events_file.read_text()
    second = report.merge_events(run)
    assert run.events_file.read_text() == merged
    assert first == second
    assert (run.path / report.SUPERVISOR_EVENTS).read_text() == supervisor


def test_merge_without_supervisor_rows_is_idempotent_too(run):
    run.events_file.unlink()
    first = report.merge_events(run)
    assert report.merge_events(run) == first
    assert first and all(e.source is not None for e in first)


def test_merged_rows_are_time_ordered_with_every_writer(run):
    events = report.merge_events(run)
    times = [e.wall_time for e in events]
    assert times == sorted(times)
    assert {e.source for e in events} == {None, 0, 1, 2}
    rows = list(read_rows(run.events_file))
    assert len(rows) == len(events)
    assert rows[0]["type"] == "up" and float(rows[0]["wall_time"]) == pytest.approx(T0)  # the supervisor's first
    assert rows[1]["type"] == "start" and float(rows[1]["wall_time"]) == pytest.approx(T0)


def test_a_failure_reported_again_by_the_next_leader_is_kept_once(run):
    events = report.collect_events(run)
    failures = [(e.source, e.term) for e in events if e.type == "failure"]
    assert failures == [(1, 2)]  # node 2's report of the same dead node 0 is a repeat


def test_a_recovery_is_kept_once_and_a_new_failure_after_a_restart_is_kept(run):
    write_events(run, 2, [
        (6.15, 51, "recovery", 0, 3, "heard from again"),
        (6.2, 51, "recovery", 0, 3, "heard from again"),
        (7.0, 60, "failure", 0, 3, "silent for an election timeout"),
    ])
    events = report.collect_events(run)
    assert [(e.type, round(e.wall_time - T0, 2)) for e in events if e.type in ("failure", "recovery")] == [
        ("failure", 4.95), ("recovery", 6.15), ("failure", 7.0)]


def test_a_membership_change_reported_by_every_member_is_kept_once(run):
    events = report.collect_events(run)
    assert [e.source for e in events if e.type == "config"] == [0]


def test_two_leaders_in_one_term_are_never_merged_away(run):
    write_events(run, 2, [(4.76, 35, "leader", 2, 2)])
    assert report.leaders_by_term(report.collect_events(run))[2] == [1, 2]


# --- trajectory ---------------------------------------------------------------------


def test_trajectory_fills_one_nodes_gap_from_the_others_and_is_written(run):
    rows = [r for r in read_rows(run.node_dir(2) / "positions.csv") if not 36 <= int(r["frame"]) <= 50]
    write_positions(run, 2, [[r[f] for f in POSITION_FIELDS] for r in rows])
    traj = report.committed_trajectory(run)
    assert sorted(traj.frames) == list(range(81))
    assert traj.disagreements == []
    assert traj.source[40] == 0 and traj.source[60] == 0
    written = list(read_rows(run.positions_file))
    assert len(written) == 81 * 3
    assert written == list(read_rows(run.node_dir(0) / "positions.csv"))


def test_trajectory_records_a_disagreement_between_nodes(run):
    rows = [[r[f] for f in POSITION_FIELDS] for r in read_rows(run.node_dir(1) / "positions.csv")]
    rows[30 * 3 + 1][2] = "0.5"  # node 1's x of agent 1 at frame 30
    write_positions(run, 1, rows)
    traj = report.committed_trajectory(run, write=False)
    assert [(d["frame"], d["agent"], d["node"], d["other"], d["what"]) for d in traj.disagreements] == [
        (30, 1, 0, 1, "differs in x")]
    assert not run.positions_file.exists()


def test_a_torn_last_frame_is_not_a_disagreement(run):
    rows = [[r[f] for f in POSITION_FIELDS] for r in read_rows(run.node_dir(1) / "positions.csv")]
    write_positions(run, 1, rows[:-1])  # killed after writing two of frame 80's three rows
    traj = report.committed_trajectory(run, write=False)
    assert traj.disagreements == [] and len(traj.frames[80]) == 3


# --- summary ------------------------------------------------------------------------


def test_summary_of_a_converged_run(run):
    s = report.finish(run)
    on_disk = json.loads(run.summary_file.read_text())
    assert on_disk == json.loads(json.dumps(s))
    assert s["converged"] is True and s["frames"] == 81 and s["last_frame"] == 80 and s["polygon_order"] == 3
    # Goal tracking from a seeded start: the worst error shrinks by 0.9 a frame.
    e0 = max(float(r["error"]) for r in read_rows(run.positions_file) if r["frame"] == "0")
    expected = math.ceil(math.log(s["tolerance"] / e0) / math.log(0.9))
    assert abs(s["frame_of_convergence"] - expected) <= 1
    assert s["elections"] == 3 and s["leaders"] == {"1": [0], "2": [1], "3": [2]}
    assert s["terms_with_two_leaders"] == [] and s["disagreements"] == 0
    # The framing rate: frame 0 first applied at 0.5 s, frame 80 at 8.5 s; `up` began at 0.
    assert s["frames_per_second"] == pytest.approx(80 / 8.0) and s["framing_s"] == pytest.approx(8.0)
    assert s["startup_s"] == pytest.approx(0.5) and s["wall_time_s"] == pytest.approx(9.0)
    assert s["commit_latency_ms"] is None
    assert set(s) >= {"converged", "frame_of_convergence", "frames", "elections", "leaders", "failovers",
                      "commit_latency_ms", "frames_per_second", "polygon_order", "disagreements"}


def test_summary_measures_the_failover_of_the_killed_leader(run):
    (failover,) = report.summary(run, write=False)["failovers"]
    assert failover["node"] == 0 and failover["term"] == 1 and failover["frame"] == 35
    assert failover["new_leader"] == 1 and failover["new_term"] == 2
    assert failover["to_leader_s"] == pytest.approx(0.25, abs=1e-5)
    assert failover["next_frame"] == 36
    # First evidence of frame >= 36: node 1's failure row at frame 37, 0.45 s after the kill,
    # one frame (at the framing rate, 80 frames in 8 s) past the one sought.
    assert failover["to_next_frame_bound_s"] == pytest.approx(0.45, abs=1e-5)
    assert failover["to_next_frame_s"] == pytest.approx(0.45 - 8 / 80, abs=1e-5)
    assert "failure by node 1" in failover["evidence"]
    assert report.summary(run, write=False)["failover_median_s"]["to_leader"] == pytest.approx(0.25, abs=1e-5)


def test_a_follower_killed_is_not_a_failover(run):
    write_events(run, None, [(4.5, 35, "simulate failure", 2, 1, "SIGKILL")])
    assert report.summary(run, write=False)["failovers"] == []


def test_summary_of_a_run_that_did_not_converge(tmp_path):
    run, _, _ = build_run(tmp_path / "run", frames=10)
    s = report.summary(run)
    assert s["converged"] is False and s["frame_of_convergence"] is None
    assert s["final_max_error"] > s["tolerance"] and s["elections"] == 0 and s["failovers"] == []


def test_commit_latency_from_the_nodes_files(run):
    (run.node_dir(0) / "latency.json").write_text(json.dumps({"count": 40, "p50": 0.8, "p99": 2.5}))
    (run.node_dir(1) / "status.json").write_text(json.dumps({"latency_ms": {"count": 400, "p50": 0.6, "p99": 1.9}}))
    lat = report.summary(run, write=False)["commit_latency_ms"]
    assert (lat["count"], lat["p50"], lat["p99"], lat["from_node"]) == (400, 0.6, 1.9, 1)
    (run.node_dir(2) / "latency.json").write_text(json.dumps({"samples_ms": [1.0, 2.0, 3.0, 4.0]}))
    lat = report.commit_latency(run)
    assert lat["count"] == 4 and lat["p50"] == 2.5 and lat["p99"] == 4.0


# --- the table ----------------------------------------------------------------------


def test_events_table_reads_like_table_iii(run):
    table = report.events_table(run)
    lines = table.splitlines()
    assert lines[1].split() == ["type", "node", "term", "frame", "time_s", "detail"]
    body = [line.split() for line in lines[3:-1]]
    assert ["leader", "0", "1", "0", "0.350"] in body
    assert ["simulate", "failure", "0", "(127.0.0.1:4321)", "1", "35", "4.500", "SIGKILL"] in body
    assert ["failure", "0", "(127.0.0.1:4321)", "2", "37", "4.950", "silent", "for", "an", "election", "timeout"] in body
    assert sum(row[0] == "failure" for row in body) == 1
    # The detail is the last column, each starting under its header.
    at = lines[1].index("detail")
    assert [line[at:] for line in lines if line.startswith("transfer")] == ["leadership to 2"]
    latex = report.events_table(run, latex=True)
    assert r"\toprule" in latex and r"simulate failure & 0 (127.0.0.1:4321) & 1 & 35 & 4.500 & SIGKILL \\" in latex


def test_events_table_of_a_run_still_going_leaves_the_files_alone(run):
    before = run.events_file.read_text()
    report.events_table(run)
    assert run.events_file.read_text() == before
    assert not (run.path / report.SUPERVISOR_EVENTS).exists()


def test_rows_without_time_are_skipped(run):
    with open(run.events_file, "a") as f:
        f.write(",,3,exit,1,,,\n")  # neither time_s nor wall_time
    assert all(e.wall_time >= T0 for e in report.collect_events(run))


def test_the_framing_rate_is_not_guessed_without_first_frame_rows():
    """A run recorded before nodes wrote first-frame rows: its rows from a
    node's start (frame 0) to its stop count the start-up, so no framing
    rate is given, rather than one that mixes the two (issue 22)."""
    from rafting.records import Event

    events = [Event(T0, 0, "start", 0, "", 0, ""), Event(T0 + 2.0, 0, "leader", 0, "", 1, ""),
              Event(T0 + 12.0, 100, "stop", 0, "", 1, "exit code 0")]
    timing = report.framing(events)
    assert timing["frames_per_second"] is None and timing["startup_s"] is None and timing["framing_s"] is None
    assert timing["wall_time_s"] == pytest.approx(12.0)
