"""figures/timeline.png (cluster/record/raft_timeline.py, issue 20 item 6):
each node's role over time from the run's records, the terms, the faults
where they happened, the commit index against time -- over a synthetic run
(tests/cluster/synthetic.py) whose story is known."""

from __future__ import annotations

import pytest

from cluster.record import raft_timeline, report
from cluster.record.raft_timeline import MAX_LANES
from tests.cluster.synthetic import build_run, failover_events, write_events

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def failover(tmp_path):
    """Scenario D's story: 0 leads term 1, is SIGKILLed at 4.5 s, 1 leads
    term 2 and hands over to 2 (term 3), 0 restarts at 6 s; all stop at 9 s."""
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    failover_events(run)
    report.finish(run)
    return run


def _roles(segments):
    return [(s.role, s.term) for s in segments]


def test_each_lane_follows_its_nodes_roles_and_terms(failover):
    tl = raft_timeline.build(failover)
    assert _roles(tl.lanes[0]) == [("follower", 0), ("candidate", 1), ("leader", 1), ("follower", 3)]
    lead = tl.lanes[0][2]
    assert (lead.start, lead.end) == (pytest.approx(0.35), pytest.approx(4.5))  # down until the restart: no bar
    assert tl.lanes[0][3].start == pytest.approx(6.05)
    assert _roles(tl.lanes[1]) == [("follower", 0), ("candidate", 2), ("leader", 2), ("follower", 3)]
    assert _roles(tl.lanes[2]) == [("follower", 0), ("candidate", 3), ("leader", 3)]
    assert tl.lanes[2][-1].end == pytest.approx(9.0)


def test_the_faults_are_marked_where_they_happened(failover):
    tl = raft_timeline.build(failover)
    seen = [(m.kind, m.node, round(m.at, 2)) for m in tl.marks]
    assert ("fault", 0, 4.5) in seen and ("recovery", 0, 6.0) in seen
    # The second leader's `failure` of the same dead node is a repeat the merge drops (cluster/record/events.py).
    assert [m for m in seen if m[0] == "failure"] == [("failure", 0, 4.95)]


def test_the_commit_index_rises_with_the_frames_and_stands_still_through_the_failover(failover):
    tl = raft_timeline.build(failover)
    times = [t for t, _ in tl.commit]
    indices = [i for _, i in tl.commit]
    assert times == sorted(times) and indices == sorted(indices)
    assert indices[0] == 1 and indices[-1] == 81  # init is entry 1, frame 80 entry 81
    during = {i for t, i in tl.commit if 4.5 <= t <= 4.75}
    assert during == {36}  # frame 35 (entry 36) from the kill until the new leader


def test_a_pause_a_pre_vote_round_and_a_partition_read_as_such(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=20)
    write_events(run, None, [(1.0, 5, "simulate failure", 2, 1, "SIGSTOP"), (2.0, 6, "simulate recovery", 2, 1,
                 "SIGCONT"), (3.0, 8, "partition", None, 1, "[1] | [0, 2]"), (4.0, 9, "heal", None, 1, "")])
    write_events(run, 0, [(0.0, 0, "start", 0, 0), (0.1, 0, "candidate", 0, 1), (0.2, 0, "leader", 0, 1),
                          (5.0, 20, "stop", 0, 1)])
    write_events(run, 1, [(0.0, 0, "start", 1, 0), (0.05, 0, "pre-vote", 1, 1, "asking 0, 2 for term 1"),
                          (3.2, 8, "pre-vote", 1, 2, "asking 0, 2 for term 2"),
                          (3.4, 8, "pre-vote", 1, 2, "lost for term 2: refused by 0, 2; granted by 1"),
                          (5.0, 20, "stop", 1, 1)])
    write_events(run, 2, [(0.0, 0, "start", 2, 0), (5.0, 20, "stop", 2, 1)])
    report.finish(run)
    tl = raft_timeline.build(run)
    # Node 1's first round ended unseen: node 0's leader row of term 1 makes it a follower.
    assert _roles(tl.lanes[1]) == [("follower", 0), ("pre-candidate", 1), ("follower", 1), ("pre-candidate", 2),
                                   ("follower", 2)]
    assert tl.lanes[1][1].end == pytest.approx(0.2)
    assert [s.role for s in tl.lanes[2]] == ["follower", "paused", "follower"]
    assert tl.lanes[2][1].start == pytest.approx(1.0) and tl.lanes[2][1].end == pytest.approx(2.0)
    assert [(m.kind, m.label) for m in tl.marks if m.kind == "network"] == [("network", "partition"),
                                                                            ("network", "heal")]
    assert raft_timeline.draw(run, tl).read_bytes().startswith(PNG)


def test_a_large_swarm_gets_a_lane_for_every_busy_node_and_says_how_many_it_left_out(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=100, frames=3, nodes=1)
    write_events(run, None, [(1.0, 2, "simulate failure", 77, 1, "SIGKILL")])
    write_events(run, 0, [(0.0, 0, "start", 0, 0), (0.2, 0, "leader", 0, 1), (2.0, 3, "stop", 0, 1)])
    for n in range(1, 100):
        write_events(run, n, [(0.0, 0, "start", n, 0), (2.0, 3, "stop", n, 1)])
    report.finish(run)
    tl = raft_timeline.build(run)
    assert len(tl.lanes) == MAX_LANES and tl.hidden == 100 - MAX_LANES
    assert {0, 77} <= set(tl.lanes)
    # Without a voters setting the first five founders vote (Settings.voting_set), the rest learn.
    assert [tl.lanes[n][0].role for n in (1, 4, 5, 77)] == ["follower", "follower", "learner", "learner"]


def test_the_commit_index_is_placed_by_the_leaders_rows_not_by_a_late_starting_learners(tmp_path):
    """A learner that starts late says frame 0 in its `start` row: that is
    how far it had applied, not how far the swarm had committed."""
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=20)
    write_events(run, 0, [(0.0, 0, "start", 0, 0), (0.2, 0, "leader", 0, 1), (2.0, 18, "stop", 0, 1)])
    write_events(run, 1, [(0.0, 0, "start", 1, 0), (2.0, 18, "stop", 1, 1)])
    write_events(run, 2, [(1.5, 0, "start", 2, 0), (2.0, 18, "stop", 2, 1)])
    report.finish(run)
    tl = raft_timeline.build(run)
    at = dict(tl.commit)
    # Frame 13 or so by 1.5 s (entry 14), not frame 0's entry 1 until the learner's row.
    assert max(i for t, i in at.items() if t < 1.5) > 9
