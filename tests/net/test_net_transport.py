"""Two or three transports on 127.0.0.1: delivery, authentication, bad input,
reconnection, bounded queues, membership changes, partitions."""

import asyncio
import logging
import socket
import struct

import pytest

from rafting.net import BindError, FrameError, NetSettings, ProtocolError
from rafting.net.connection import dial
from rafting.net.framing import encode_frame
from rafting.net.handshake import Hello, NONCE_SIZE, decode

from net_helpers import CLUSTER, HOST, TOKEN, Inbox, close_all, eventually, link, run, send_until, transport

pytestmark = pytest.mark.timeout(30)
NET = "rafting.net.transport"


def warnings_of(caplog, logger=NET):
    return [r.getMessage() for r in caplog.records if r.name == logger and r.levelno == logging.WARNING]


def test_two_transports_exchange_messages_in_order():
    async def go():
        a, b = await transport(1), await transport(2)
        link(a, b)
        await eventually(lambda: a.connected(2) and b.connected(1), what="connections")
        for i in range(200):
            assert a.send(2, b"a%d" % i)
            assert b.send(1, b"b%d" % i)
        await eventually(lambda: len(b._on_message.got) == 200 and len(a._on_message.got) == 200)
        assert b._on_message.got == [(1, b"a%d" % i) for i in range(200)]
        assert a._on_message.got == [(2, b"b%d" % i) for i in range(200)]
        assert a.stats()["peers"][2]["sent"] == 200
        await close_all(a, b)
    run(go())


def test_exchange_under_uvloop():
    uvloop = pytest.importorskip("uvloop")

    async def go():
        a, b = await transport(1), await transport(2)
        link(a, b)
        await send_until(a, 2, b._on_message, b"over uvloop")
        await send_until(b, 1, a._on_message, b"and back")
        await close_all(a, b)

    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        runner.run(asyncio.wait_for(go(), 10))


@pytest.mark.parametrize("wrong", [{"token": "wrong-token"}, {"cluster": "other-cluster"}])
def test_misconfigured_peer_refused_and_logged_while_correct_peer_works(caplog, wrong):
    async def go():
        b = await transport(2)
        a = await transport(1, {2: b.address})
        bad = await transport(3, {2: b.address}, **wrong)
        await eventually(lambda: b.counters["refused"] >= 3, what="repeated refusals")
        await send_until(a, 2, b._on_message, b"hello from a correct peer")
        assert not bad.connected(2)
        assert all(s == 1 for s, _ in b._on_message.got)
        await close_all(a, b, bad)
    with caplog.at_level(logging.WARNING):
        run(go())
    server_side = [m for m in warnings_of(caplog) if m.startswith("refused connection from 127.0.0.1:")]
    assert len(server_side) >= 3  # one line per refused attempt
    reason = "wrong cluster token" if "token" in wrong else "wrong cluster id 'other-cluster'"
    assert all(reason in m for m in server_side)
    client_side = [m for m in warnings_of(caplog, "rafting.net.peer_link") if m.startswith("cannot connect to node 2")]
    assert len(client_side) == 1 and reason in client_side[0]  # said once, not per retry


async def raw_exchange(addr, data, *, half_close=True):
    """Send `data` on a raw socket; return what the node sends back before it
    hangs up (raises if it does not hang up)."""
    reader, writer = await asyncio.open_connection(*addr)
    writer.write(data)
    if half_close:
        writer.write_eof()
    got = await asyncio.wait_for(reader.read(), 5)
    writer.close()
    return got


def hello_frame(**kw):
    h = dict(cluster_id=CLUSTER, role="peer", node_id=7, nonce=b"n" * NONCE_SIZE)
    h.update(kw)
    return encode_frame(Hello(**h).encode())


@pytest.mark.parametrize("data, reason", [
    (b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", "exceeds the maximum"),
    (b"\xff\xff\xff\xff", "4294967295 exceeds the maximum"),
    (encode_frame(b"\xc1 not msgpack"), "malformed handshake frame"),
    (encode_frame(b"\x93\x01\x02\x03"), "expected a map"),
    (hello_frame()[:10], "closed in the middle of a frame"),
    (b"", "closed while waiting for hello"),
    (hello_frame(version=2), "protocol version 2 not supported"),
])
def test_garbage_closes_only_that_connection(caplog, data, reason):
    async def go():
        a, b = await transport(1), await transport(2)
        link(a, b)
        await send_until(a, 2, b._on_message, b"before")
        got = await raw_exchange(b.address, data)
        await send_until(a, 2, b._on_message, b"after")
        await send_until(b, 1, a._on_message, b"still both ways")
        await close_all(a, b)
        return got
    with caplog.at_level(logging.WARNING):
        got = run(go())
    lines = [m for m in warnings_of(caplog) if "refused connection" in m]
    assert len(lines) == 1 and reason in lines[0] and "127.0.0.1:" in lines[0], lines
    if got:  # what the node said before hanging up is a reject naming the reason
        (frame,) = [got[4:]]
        assert reason.split()[0] in decode(frame).reason


def test_raw_client_that_never_speaks_is_dropped(caplog):
    async def go():
        b = await transport(2, config=NetSettings(handshake_timeout=0.05))
        reader, writer = await asyncio.open_connection(*b.address)
        assert await asyncio.wait_for(reader.read(), 5) == b""
        writer.close()
        await b.close()
    with caplog.at_level(logging.WARNING):
        run(go())
    assert any("no handshake within" in m for m in warnings_of(caplog, "rafting.net.listener"))


@pytest.mark.parametrize("after_handshake, reason", [
    (struct.pack(">I", 2**31), "exceeds the maximum frame size"),
    (encode_frame(b"x" * 100)[:50], "closed in the middle of a frame"),
])
def test_bad_frames_from_an_authenticated_peer_close_its_connection(caplog, after_handshake, reason):
    async def go():
        b = await transport(2, config=NetSettings(max_frame_size=1 << 20))
        conn, server = await dial(b.address, cluster_id=CLUSTER, token=TOKEN, role="peer", node_id=7)
        assert server == 2
        conn.write_frame(b"fine")
        conn.write_raw(after_handshake)
        conn.writer.write_eof()
        assert await asyncio.wait_for(conn.reader.read(), 5) == b""
        conn.abort()
        await eventually(lambda: b.counters["closed_bad"] == 1)
        await b.close()
        return b._on_message.got
    with caplog.at_level(logging.WARNING):
        got = run(go())
    assert got == [(7, b"fine")]
    lines = warnings_of(caplog)
    assert len(lines) == 1 and lines[0].startswith("closed connection from node 7 at 127.0.0.1:")
    assert reason in lines[0]


def test_payload_rejected_by_on_message_closes_that_connection_only(caplog):
    async def go():
        def on_message(sender, payload):
            if payload == b"poison":
                raise ProtocolError("undecodable message")
            inbox(sender, payload)
        inbox = Inbox()
        downs = []
        a = await transport(1, on_peer_down=downs.append)
        b = await transport(2, on_message=on_message)
        link(a, b)
        await send_until(a, 2, inbox, b"one")
        a.send(2, b"poison")
        await eventually(lambda: downs == [2], what="on_peer_down at the sender")
        await send_until(a, 2, inbox, b"two")  # reconnected
        await close_all(a, b)
    with caplog.at_level(logging.WARNING):
        run(go())
    lines = warnings_of(caplog)
    assert len(lines) == 1 and "closed connection from node 1" in lines[0]
    assert "undecodable message" in lines[0]


def test_reconnects_to_a_peer_restarted_on_the_same_port():
    async def go():
        downs = []
        a = await transport(1, on_peer_down=downs.append)
        b = await transport(2)
        link(a, b)
        port = b.address[1]
        await send_until(a, 2, b._on_message, b"to the first b")
        assert not a.closed_by_peer(2)
        await b.close()
        await eventually(lambda: downs == [2], what="on_peer_down")
        assert a.closed_by_peer(2)  # its end closed it: the failure table's evidence (rafting/agent/silence.py)
        assert not a.send(3, b"unknown peer")
        for i in range(5):
            a.send(2, b"while down %d" % i)  # queued or lost; never an error
        b2 = await transport(2, {1: a.address}, port=port)
        await send_until(a, 2, b2._on_message, b"to the second b")
        await send_until(b2, 1, a._on_message, b"from the second b")
        assert a.stats()["peers"][2]["connects"] == 2 and not a.closed_by_peer(2)
        await close_all(a, b2)
        assert downs == [2]  # closing is not a peer going down
    run(go())


def unused_port():
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def test_a_peer_never_reached_is_not_taken_for_gone():
    """Its port refuses us, but it may not have started yet: only a peer
    once reached and then closed (or refusing since) is gone."""
    async def go():
        a = await transport(1, {2: (HOST, unused_port())})
        await eventually(lambda: a.stats()["peers"][2]["connects"] == 0 and a._links[2].closed_by_peer,
                         what="a refused dial")
        assert not a.closed_by_peer(2)
        await a.close()
    run(go())


def test_queue_is_bounded_when_the_peer_is_unreachable():
    async def go():
        cfg = NetSettings(queue_messages=10, queue_bytes=1000)
        a = await transport(1, {2: (HOST, unused_port())}, config=cfg)
        for i in range(100):
            assert a.send(2, b"m%03d" % i)
        s = a.stats()["peers"][2]
        assert (s["queued"], s["dropped"], s["connected"]) == (10, 90, False)
        assert list(a._links[2].queue) == [b"m%03d" % i for i in range(90, 100)]  # oldest dropped
        for _ in range(10):
            a.send(2, b"x" * 300)  # the byte bound binds first
        assert a._links[2].queued_bytes <= 1000
        await a.close()
    run(go())


def test_a_peer_that_stops_reading_costs_bounded_memory():
    async def go():
        stuck = asyncio.Event()

        async def never_returns(sender, payload):
            await stuck.wait()  # like a SIGSTOPped process: nothing is read any more

        cfg = NetSettings(queue_messages=64)
        b = await transport(2, on_message=never_returns)
        a = await transport(1, {2: b.address}, config=cfg)
        await eventually(lambda: a.connected(2))
        chunk = b"z" * 65536
        for _ in range(20):  # 20 x 50 x 64 KiB = 64 MiB offered, far beyond socket buffers
            for _ in range(50):
                a.send(2, chunk)
            await asyncio.sleep(0.001)
        s = a.stats()["peers"][2]
        assert s["dropped"] > 0 and s["queued"] <= 64
        assert a._links[2].conn.writer.transport.get_write_buffer_size() <= 2 * cfg.batch_bytes
        stuck.set()
        await close_all(a, b)
    run(go())


def test_block_drops_both_directions_until_heal():
    async def go():
        a, b, c = await transport(1), await transport(2), await transport(3)
        link(a, b, c)
        await send_until(a, 2, b._on_message, b"a->b before")
        await send_until(b, 1, a._on_message, b"b->a before")
        a.block([2])
        assert a.blocked == {2}
        assert not a.send(2, b"a->b blocked")
        for _ in range(20):
            b.send(1, b"b->a blocked")
        await send_until(a, 3, c._on_message, b"a->c during")  # others unaffected
        await send_until(c, 1, a._on_message, b"c->a during")
        await eventually(lambda: a.counters["blocked_in"] == 20)
        assert b"b->a blocked" not in a._on_message.payloads()
        assert b"a->b blocked" not in b._on_message.payloads()
        assert a.connected(2)  # a partition closes nothing
        a.heal()
        await send_until(a, 2, b._on_message, b"a->b after")
        await send_until(b, 1, a._on_message, b"b->a after")
        await close_all(a, b, c)
    run(go())


def test_a_new_block_set_replaces_the_old_one():
    async def go():
        a, b, c = await transport(1), await transport(2), await transport(3)
        link(a, b, c)
        a.block([2])
        a.set_blocked([3])  # a new partition, not one more peer cut off
        assert a.blocked == {3}
        await send_until(a, 2, b._on_message, b"a->b heard again")
        await send_until(b, 1, a._on_message, b"b->a heard again")
        assert not a.send(3, b"a->c blocked")
        a.set_blocked([])
        await send_until(a, 3, c._on_message, b"a->c healed")
        await close_all(a, b, c)
    run(go())


def test_a_peer_connection_stalled_by_a_partition_is_closed_not_left_to_tcp_backoff():
    # TCP_USER_TIMEOUT: a connection whose data goes unacknowledged (a cut network) is closed and
    # dialled anew, so after the heal the peer is reached within about that, not after TCP's
    # doubling retransmission delay (seen at 2.5 s after a 10 s cut in a --netns run).
    async def go():
        a, b = await transport(1), await transport(2)
        link(a, b)
        await send_until(a, 2, b._on_message, b"a->b")
        sock = a._links[2].conn.writer.get_extra_info("socket")
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_USER_TIMEOUT) == int(a.config.stall_timeout * 1000)
        await close_all(a, b)
    run(go())


def test_membership_changes():
    async def go():
        a, b, c = await transport(1), await transport(2), await transport(3)
        a.set_peers({1: a.address, 2: b.address})  # own id ignored
        assert set(a.peers) == {2}
        await send_until(a, 2, b._on_message, b"to b")
        a.add_peer(3, c.address)
        await send_until(a, 3, c._on_message, b"to c")
        a.remove_peer(2)
        assert not a.send(2, b"gone") and not a.connected(2)
        a.set_peers({3: c.address})
        assert set(a.peers) == {3}
        await close_all(a, b, c)
    run(go())


def test_a_stopped_link_is_freed_while_its_peer_still_sends_to_us():
    """A link removed while its peer's incoming connection stays up (a leader
    stepping down stops its links to learners; the learners keep answering
    on theirs) was kept alive by that connection's handler, with its
    cancelled task, the task's traceback and the last batch it wrote: a
    200-agent node held about 2.4 MiB of them after losing its lead."""
    import gc
    import weakref

    async def go():
        a, b = await transport(1), await transport(2)
        link(a, b)
        await send_until(a, 2, b._on_message, b"to b")
        await send_until(b, 1, a._on_message, b"to a")  # b's connection into a: a handler in a
        stopped = weakref.ref(a._links[2])
        a.remove_peer(2)
        await asyncio.sleep(0.05)  # the link's task ends
        gc.collect()
        assert stopped() is None, [type(r).__name__ for r in gc.get_referrers(stopped())]
        await send_until(b, 1, a._on_message, b"still heard")  # its connection into a still serves
        await close_all(a, b)
    run(go())


def test_a_link_holds_no_batch_it_has_written_while_the_fast_path_carries_the_rest():
    """The pump's frame waits for as long as `enqueue`'s fast path carries
    every message; it kept its last batch alive all that time: a 300-agent
    leader held its learners' catch-up batches, 43 MiB."""
    import gc
    import types

    async def go():
        a, b = await transport(1), await transport(2)
        a.add_peer(2, b.address)
        big = bytes(300_000)
        for i in range(5):  # before the link has connected: queued, then written by the pump
            assert a.send(2, big if i == 4 else b"queued %d" % i)  # the last batch's last message
        await eventually(lambda: len(b._on_message.got) == 5, what="the queued batch")
        await send_until(a, 2, b._on_message, b"by the fast path")
        gc.collect()
        held = [r for r in gc.get_referrers(big) if isinstance(r, (list, types.CoroutineType, types.FrameType))
                and getattr(r, "__qualname__", getattr(getattr(r, "f_code", None), "co_name", "")) != "go"]
        assert held == [], held
        await close_all(a, b)
    run(go())


def test_connection_to_the_wrong_node_is_refused(caplog):
    async def go():
        c = await transport(3)
        a = await transport(1, {2: c.address})  # the address holds node 3, not 2
        await eventually(lambda: c.counters["refused"] >= 1)
        assert not a.connected(2)
        await close_all(a, c)
    with caplog.at_level(logging.WARNING):
        run(go())
    assert any("expected node 2" in m for m in warnings_of(caplog))


def test_busy_port_raises_a_clear_error():
    async def go():
        a = await transport(1)
        with pytest.raises(BindError, match=f"127.0.0.1:{a.address[1]}"):
            await transport(2, port=a.address[1])
        await a.close()
    run(go())


def test_oversized_send_is_the_callers_error():
    async def go():
        a = await transport(1, {2: (HOST, unused_port())}, config=NetSettings(max_frame_size=100))
        with pytest.raises(FrameError):
            a.send(2, b"x" * 101)
        await a.close()
    run(go())
