"""The failure table tells the truth at 30 agents (issue 22): 30 agent
processes, 5 of them voters, log no `failure` row while 25 learners connect
at start-up and the swarm frames, and then one for each node killed -- a
learner, a follower voter, the leader -- and for no other node, up to the
stop at the end (cluster/record/failures.py holds each row against the
faults).  Each is killed once the leader has heard it (its progress shows
it): a node killed before it was ever heard is named only once the
start-up bound is over, or its connection closed (rafting/agent/silence.py).
No time is asserted: each wait is a deadline on a loaded machine.  A
learner starved for seconds (nice 19 on a machine loaded far past its
cores) may be named silent with its connection open: such a row counts as
false unless the learner was indeed left behind (BEHIND frames at the end)."""

from __future__ import annotations

import pytest

from cluster.record.failures import judge
from cluster.record.run import Run

AGENTS, VOTERS = 30, 5
WAIT_S = 120.0  # a generous deadline for each step: the machine may be loaded
BEHIND = 20  # frames: a node this far behind at the end was unresponsive indeed


def failure_rows(c, writer: int, node: int) -> list[dict]:
    return [r for r in c.rows(writer, "events.csv") if r["type"] == "failure" and r["node"] == str(node)]


@pytest.mark.timeout(600)
def test_thirty_agents_log_a_failure_row_for_each_killed_node_and_for_no_other(cluster):
    c = cluster(AGENTS, cluster={"voters": VOTERS})
    c.start()
    leader = c.wait_leader(timeout=WAIT_S)

    leader = c.wait_heard_by_leader(AGENTS, timeout=WAIT_S)
    frame = c.status(leader)["frame"]
    c.wait_until(lambda: c.status(leader)["frame"] >= frame + 20, "20 healthy frames more", timeout=WAIT_S)

    learner = AGENTS - 1
    voter = min(v for v in range(VOTERS) if v != leader)
    for victim in (learner, voter):
        c.kill(victim)
        c.wait_until(lambda v=victim: failure_rows(c, leader, v), f"the failure row of node {victim}", timeout=WAIT_S)
    c.kill(leader)
    live = [n for n in range(VOTERS) if n not in (voter, leader)]
    successor = c.wait_leader(ids=live, timeout=WAIT_S)
    c.wait_until(lambda: failure_rows(c, successor, leader), f"the failure row of node {leader}", timeout=WAIT_S)
    c.request(successor, {"op": "ending"})  # as the supervisor does before it stops the followers
    c.stop()

    table = judge(Run.of(c.run).events)
    last = {n: max((int(r["frame"]) for r in c.rows(n, "positions.csv")), default=-1) for n in range(AGENTS)}
    # On a machine loaded far past its cores a learner at nice 19 may get no CPU for seconds: a row
    # naming one silent with its connection open is true then, and only then -- when it fell behind.
    detected = {d.fault.node: d.row for d in table.detections if d.fault.type == "simulate failure"}
    starved = {n for n in range(AGENTS) if n not in detected and last[n] < max(last.values()) - BEHIND}
    false = [(e.node, e.detail, e.frame, last[e.node]) for e in table.unexplained
             if not ("connection open" in e.detail and e.node in starved)]
    assert false == []
    assert sorted(detected) == sorted({learner, voter, leader})
    assert all(row is not None for row in detected.values()), detected
