"""Issue 16's real-process Done-when: clean crashes never wedge the cluster.

Three nodes that snapshot after every entry (`snapshot_entries = 1`, so a
compaction -- the window of item 1 -- is open nearly all the time); each
round SIGKILLs and restarts each follower in turn and then the leader, 20
rounds, 60 kills.  After each restart a leader must be known within 2 s;
nothing synced was lost, so no node may abstain (`lost_tail_term`) at the
end; and `check` must pass the run.  Before the fix every node could come
back abstaining, refuse every vote, and leave the cluster leaderless for
good.

Between two kills the restarted node is let back in (it follows the leader
and has applied what the leader had committed): killing the next node
before that would take the quorum away, which is not what is tested here.
"""

from __future__ import annotations

import signal
import time

import pytest

from cluster.record.check import check, passed

ROUNDS = 20
LEADER_WITHIN_S = 2.0  # the bound, from the restart to a known leader
REJOIN_S = 10.0  # generous: the restarted node follows the leader and has caught up
SETTLE_S = 10.0  # at the end, for a node that still abstains to stop (it should not have to)
FAST = {"dt": 0.05}  # many entries, so many compactions, between the kills


def _leader_after(c, began: float) -> tuple[int, float]:
    """The leader and the seconds from `began` until some node said it leads."""
    leader = c.wait_leader(timeout=LEADER_WITHIN_S + 3.0)  # measured below, so a miss says by how much
    return leader, time.monotonic() - began


def _rejoin(c, node: int) -> None:
    """Wait until `node` answers, follows the leader and has applied the
    leader's commit as it was when `node` first answered."""
    def following():
        leader = c.leader()
        st = c.status(node, timeout=0.5)
        return leader is not None and st["leader"] == leader and (leader, c.status(leader)["commit"])

    leader, target = c.wait_until(following, f"node {node} to follow the leader", timeout=REJOIN_S)
    c.wait_until(lambda: c.status(node, timeout=0.5)["applied"] >= target,
                 f"node {node} to apply the leader's commit {target}", timeout=REJOIN_S)


def _came_back_abstaining(c) -> list[str]:
    """Every start at which a node abstained, from its events.csv: the
    agent writes an `abstain` row saying what it lost when it opens
    abstaining (its end, or its being forgotten, is another `abstain` row)."""
    return [f"node {n} at {e['time_s']} s: {e['detail']}" for n in c.ids for e in c.rows(n, "events.csv")
            if e["type"] == "abstain" and e["detail"].startswith("lost")]


@pytest.mark.timeout(600)
def test_sigkill_and_restart_of_every_node_in_turn_never_leaves_the_cluster_without_a_leader(cluster):
    c = cluster(3, raft={"snapshot_entries": 1}, formation=FAST)
    began_test = time.monotonic()
    c.start()
    c.wait_leader(timeout=20)
    waits: list[tuple[float, int, str, int]] = []  # (seconds to a leader, round, role, node)
    for round_ in range(1, ROUNDS + 1):
        leader = c.wait_leader()
        for role, node in [("follower", f) for f in c.ids if f != leader] + [("leader", leader)]:
            if role == "leader":
                node = c.wait_leader()  # the leader now, should the follower restarts have moved it
            c.kill(node, signal.SIGKILL)
            assert c.wait_exit(node) == -signal.SIGKILL
            began = time.monotonic()
            c.start_node(node)
            try:
                _, seconds = _leader_after(c, began)
            except AssertionError as exc:
                raise AssertionError(f"round {round_}: no leader after the restart of {role} {node}: {exc}; "
                                     f"statuses {c.statuses()}") from None
            waits.append((seconds, round_, role, node))
            _rejoin(c, node)
    abstained = _came_back_abstaining(c)
    worst = max(waits)
    by_role = {role: max(w[0] for w in waits if w[2] == role) for role in ("follower", "leader")}
    print(f"{len(waits)} restarts in {time.monotonic() - began_test:.1f} s; seconds to a leader after a restart: "
          f"worst {worst[0]:.3f} (round {worst[1]}, {worst[2]} {worst[3]}; after a follower's "
          f"{by_role['follower']:.3f}, after the leader's {by_role['leader']:.3f}), "
          f"median {sorted(w[0] for w in waits)[len(waits) // 2]:.3f}; "
          f"restarted nodes that came back abstaining: {len(abstained)}")
    late = [w for w in waits if w[0] > LEADER_WITHIN_S]
    assert not late, f"a leader took more than {LEADER_WITHIN_S:g} s after {len(late)} restart(s): {late}"
    # A clean crash loses nothing synced: no node abstains at the end.  (One
    # restarted abstaining would still end it once it matches a leader's log;
    # the list above says whether any did.)
    still = lambda: {i: s["lost_tail_term"] for i, s in c.statuses().items() if s["lost_tail_term"]}  # noqa: E731
    try:
        c.wait_until(lambda: not still(), "no node to abstain", timeout=SETTLE_S)
    except AssertionError:
        raise AssertionError(f"nodes abstain at the end: {still()}; came back abstaining: {abstained}") from None
    assert c.stop() == []
    verdicts = check(c.run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)
    assert not abstained, f"nodes came back abstaining after a clean SIGKILL: {abstained}"
