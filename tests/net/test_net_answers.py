"""A peer we keep no link to is answered on the connection it opened, and
the dialling side's link reads the answer there (issue 22: a learner dials
nobody; at 200 agents a leader held two connections per learner)."""

import asyncio

from net_helpers import Inbox, close_all, eventually, run, send_until, transport


async def _leader_and_learner():
    """1 keeps a link to 2; 2 keeps none (a learner)."""
    leader, learner = await transport(1), await transport(2)
    leader.add_peer(2, learner.address)
    await send_until(leader, 2, learner._on_message, b"append")
    return leader, learner


def test_a_peer_with_no_link_is_answered_on_the_connection_it_opened():
    async def go():
        leader, learner = await _leader_and_learner()
        assert 1 not in learner.peers and learner.connection_counts()["dials"] == 0
        for i in range(50):
            assert learner.send(1, b"answer %d" % i)
        await eventually(lambda: len(leader._on_message.payloads(2)) == 50, what="the answers")
        assert leader._on_message.payloads(2) == [b"answer %d" % i for i in range(50)]  # in order
        assert learner.counters["answered"] == 50
        assert learner.connection_counts()["dials"] == 0  # it never dialled
        assert leader.connection_counts()["accepted"] == 0  # nor was anything accepted there
        await close_all(leader, learner)
    run(go())


def test_an_answer_to_a_peer_whose_connection_is_gone_is_dropped_and_a_new_one_serves():
    async def go():
        leader, learner = await _leader_and_learner()
        leader.remove_peer(2)
        await eventually(lambda: 1 not in learner._incoming, what="the leader's connection closed")
        assert learner.send(1, b"lost") is False  # nobody to answer: no link, no connection
        assert learner.counters["unknown_peer"] == 1
        leader.add_peer(2, learner.address)  # the leader dials again
        await send_until(leader, 2, learner._on_message, b"append again")
        await send_until(learner, 1, leader._on_message, b"answer")
        await close_all(leader, learner)
    run(go())


def test_a_blocked_peer_is_neither_answered_nor_heard_on_its_own_connection():
    async def go():
        leader, learner = await _leader_and_learner()
        learner.block([1])
        assert learner.send(1, b"answer") is False
        assert learner.counters["blocked_out"] == 1
        heard = len(learner._on_message.got)
        leader.send(2, b"not heard")
        await eventually(lambda: learner.counters["blocked_in"] >= 1, what="the blocked message")
        assert len(learner._on_message.got) == heard
        learner.heal()
        await send_until(learner, 1, leader._on_message, b"healed")
        await close_all(leader, learner)
    run(go())


def test_a_link_that_is_answered_still_waits_for_a_slow_socket():
    """The link's connection is read by the take-over protocol; its writes'
    flow control must still reach `drain()`, or a link to a peer that stops
    reading would fill memory instead of its bounded queue."""
    async def go():
        inbox = Inbox()
        leader, learner = await transport(1), await transport(2, on_message=inbox)
        leader.add_peer(2, learner.address)
        await send_until(leader, 2, inbox, b"hello")
        learner._incoming[1].writer.transport.pause_reading()  # 2 stops reading 1's connection
        big = bytes(1_000_000)
        for _ in range(64):
            leader.send(2, big)
            await asyncio.sleep(0)
        await asyncio.sleep(0.2)
        link = leader._links[2]
        buffered = link.conn.writer.transport.get_write_buffer_size()
        assert buffered < 16 * 1_000_000, buffered  # held back by drain(), not all in the socket's buffer
        assert link.queue, "the pump writes no more while the socket is full"
        learner._incoming[1].writer.transport.resume_reading()
        await eventually(lambda: not link.queue, timeout=10, what="the queue drained once read again")
        await close_all(leader, learner)
    run(go())
