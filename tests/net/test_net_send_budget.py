"""All outgoing queues of a node together stay within one budget
(rafting/net/budget.py, NetSettings.queue_bytes_total): each peer's queue
was bounded on its own only, so a leader of a hundred agents could hold
ninety-nine full queues for starved learners.  Past the budget the
slowest learners lose their oldest messages first; a voter's queue is
trimmed only when no learner has anything queued."""

import asyncio
import socket

import pytest

from rafting.net import NetSettings

from net_helpers import HOST, eventually, run, transport

pytestmark = pytest.mark.timeout(30)
MSG = 1000  # bytes per message in these tests


def unreachable() -> tuple[str, int]:
    """An address nobody listens on: every message sent there stays queued."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return (HOST, s.getsockname()[1])


def queued(t, peer: int) -> list[bytes]:
    return list(t._links[peer].queue)


def msg(peer: int, i: int) -> bytes:
    return b"%03d:%05d:" % (peer, i) + b"x" * (MSG - 10)


def test_outgoing_memory_is_capped_node_wide_not_only_per_peer():
    async def go():
        cfg = NetSettings(queue_messages=1000, queue_bytes=20 * MSG, queue_bytes_total=50 * MSG)
        peers = {p: unreachable() for p in range(2, 12)}  # ten peers, each may hold 20 messages
        a = await transport(1, peers, config=cfg)
        a.set_shed_first(range(3, 12))  # 2 votes, the others are learners
        for i in range(30):
            for p in peers:
                assert a.send(p, msg(p, i))
        per_peer = {p: a._links[p].queued_bytes for p in peers}
        assert all(b <= 20 * MSG for b in per_peer.values())
        assert sum(per_peer.values()) == a.budget.queued <= 50 * MSG  # not 10 x 20 messages
        assert a.stats()["queued_bytes"] == a.budget.queued
        assert per_peer[2] == 20 * MSG  # the voter kept a full queue
        assert sum(a.stats()["peers"][p]["shed"] for p in peers) > 0
        await a.close()
        assert a.budget.queued == 0
    run(go())


def test_past_the_node_wide_cap_the_slowest_learner_loses_its_oldest_messages_first():
    async def go():
        cfg = NetSettings(queue_messages=1000, queue_bytes=100 * MSG, queue_bytes_total=16 * MSG)
        a = await transport(1, {p: unreachable() for p in (2, 3, 4)}, config=cfg)
        a.set_shed_first({3, 4})
        for p, n in ((3, 8), (4, 4), (2, 4)):  # learner 3 drains slowest: 8 messages wait
            for i in range(n):
                a.send(p, msg(p, i))
        assert a.budget.queued == 16 * MSG
        a.send(2, msg(2, 4))  # one more, to the voter: 17 messages, one too many
        assert queued(a, 3) == [msg(3, i) for i in range(1, 8)]  # learner 3's oldest went
        assert queued(a, 4) == [msg(4, i) for i in range(4)]
        assert queued(a, 2) == [msg(2, i) for i in range(5)]
        a.send(4, msg(4, 4))  # to a learner: the fullest learner (3) still pays
        assert queued(a, 3) == [msg(3, i) for i in range(2, 8)]
        assert len(queued(a, 4)) == 5 and a.budget.queued == 16 * MSG
        s = a.stats()["peers"]
        assert (s[3]["shed"], s[4]["shed"], s[2]["shed"]) == (2, 0, 0)
        await a.close()
    run(go())


def test_a_voter_is_trimmed_by_the_node_wide_cap_only_when_no_learner_has_anything_queued():
    async def go():
        cfg = NetSettings(queue_messages=1000, queue_bytes=100 * MSG, queue_bytes_total=10 * MSG)
        a = await transport(1, {p: unreachable() for p in (2, 3, 4)}, config=cfg)
        a.set_shed_first({4})  # learner 4 has nothing queued
        for p, n in ((2, 6), (3, 4)):
            for i in range(n):
                a.send(p, msg(p, i))
        a.send(3, msg(3, 4))
        assert queued(a, 2) == [msg(2, i) for i in range(1, 6)]  # the fullest voter queue lost its oldest
        assert len(queued(a, 3)) == 5 and a.budget.queued == 10 * MSG
        assert not a.send(4, b"y" * (11 * MSG))  # larger than the whole budget: dropped at once
        await a.close()
    run(go())


def test_the_budget_counts_what_leaves_a_queue_written_discarded_or_removed():
    async def go():
        cfg = NetSettings(queue_bytes_total=1000 * MSG)
        b = await transport(2)
        a = await transport(1, {2: b.address, 3: unreachable(), 4: unreachable()}, config=cfg)
        for i in range(50):
            a.send(2, msg(2, i))  # queued while the link connects, then written
            a.send(3, msg(3, i))
            a.send(4, msg(4, i))
        assert a.budget.queued >= 100 * MSG
        await eventually(lambda: len(b._on_message.got) == 50, what="the queued messages delivered")
        await eventually(lambda: a._links[2].queued_bytes == 0)
        assert a.budget.queued == 100 * MSG
        a.block([3])  # a partition loses what was queued
        assert a.budget.queued == 50 * MSG
        a.remove_peer(4)
        assert a.budget.queued == 0
        await asyncio.gather(a.close(), b.close())
    run(go())
