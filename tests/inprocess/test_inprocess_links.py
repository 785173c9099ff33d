"""Whom each node keeps a connection to (rafting/agent/peers.py `wanted`):
the leader every member, a voter the voters, a learner nobody (it answers
its leader on the leader's own connection) -- and after a failover the new
leader reaches every learner, so the learners go on applying frames.  Real nodes on one event loop over loopback TCP
(cluster/testbed/inprocess.py)."""

from __future__ import annotations

from tests.node_files import FAST

AGENTS, VOTERS = 7, 3


def links(c, node: int) -> int:
    return c.status(node)["connections"]["links"]


def test_the_leader_reaches_everyone_a_voter_the_voters_a_learner_nobody_and_so_again_after_a_failover(cluster):
    c = cluster(AGENTS, cluster={"voters": VOTERS}, formation=FAST)
    c.start()
    leader = c.wait_leader()
    learners = range(VOTERS, AGENTS)

    def settled(leader: int, voters: list[int]) -> bool:
        st = c.statuses(voters + list(learners))
        return (all(s["leader"] == leader for s in st.values()) and links(c, leader) == AGENTS - 1
                and all(links(c, n) == VOTERS - 1 for n in voters if n != leader)
                and all(links(c, n) == 0 for n in learners))

    c.wait_until(lambda: settled(leader, list(range(VOTERS))), "links by role", timeout=20)
    counts = c.status(leader)["connections"]
    assert counts["connects"] >= AGENTS - 1 and counts["refused"] == 0, counts
    assert all(c.status(n)["connections"]["dials"] == 0 for n in learners)  # never dialled anyone
    frame = min(c.status(n)["frame"] for n in learners)

    c.stop_node(leader)
    rest = [n for n in range(VOTERS) if n != leader]
    new = c.wait_leader(rest, timeout=20, exclude={leader})
    c.wait_until(lambda: settled(new, rest), "links by role under the new leader", timeout=20)
    c.wait_until(lambda: all(c.status(n)["frame"] >= frame + 10 for n in learners),
                 "every learner applying frames from the new leader", timeout=20)
    assert all(c.status(n)["connections"]["dials"] == 0 for n in learners)
