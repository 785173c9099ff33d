"""After its handshake a peer's connection is read by the socket's own read
callback (rafting/net/inbound.py): each frame reaches on_message at once,
with no task woken and no turn of the loop per message, in order, and
nothing already read when the connection is taken over is lost."""

import asyncio

from rafting.net.connection import dial
from rafting.net.framing import FrameDecoder, encode_frame
from rafting.net.inbound import FramePush

from net_helpers import CLUSTER, TOKEN, eventually, run, transport


def test_a_peers_frames_are_handed_over_by_the_read_callback_not_by_a_woken_task():
    async def go():
        got = []
        b = await transport(2, on_message=lambda sender, p: got.append((sender, p, asyncio.current_task())))
        conn, _ = await dial(b.address, cluster_id=CLUSTER, token=TOKEN, role="peer", node_id=7)
        conn.write_raw(b"".join(encode_frame(b"m%d" % i) for i in range(3)))
        await eventually(lambda: len(got) == 3)
        conn.abort()
        await b.close()
        return got
    got = run(go())
    assert [(s, p) for s, p, _ in got] == [(7, b"m0"), (7, b"m1"), (7, b"m2")]
    assert all(task is None for _, _, task in got), "delivered from a task, a loop turn after the read"


class _Transport:
    def __init__(self):
        self.protocol = asyncio.Protocol()  # the stream protocol a take-over replaces
        self.reading = False

    def get_protocol(self):
        return self.protocol

    def set_protocol(self, protocol):
        self.protocol = protocol

    def is_reading(self):
        return self.reading

    def resume_reading(self):
        self.reading = True

    def pause_reading(self):
        self.reading = False

    def is_closing(self):
        return False


class _Conn:
    """What a connection holds when it is taken over: frames decoded and not
    yet read, bytes its stream reader holds, half a frame in its decoder."""

    def __init__(self, frames, unread, partial):
        self.writer = type("W", (), {"transport": _Transport()})()
        self.decoder = FrameDecoder()
        assert self.decoder.feed(partial) == []
        self._taken = (frames, unread, False)

    def take_buffered(self):
        return self._taken


def test_frames_read_before_the_take_over_are_delivered_first_and_in_order():
    async def go():
        whole = encode_frame(b"c")
        conn = _Conn([b"a", b"b"], whole[3:] + encode_frame(b"d"), whole[:3])
        got = []
        push = FramePush.take_over(conn, got.append)
        assert conn.writer.transport.protocol is push and conn.writer.transport.reading
        push.data_received(encode_frame(b"e"))
        push.eof_received()
        await push.done
        return got
    assert run(go()) == [b"a", b"b", b"c", b"d", b"e"]


def test_a_handler_that_waits_holds_back_the_next_frames_until_it_is_done():
    async def go():
        conn = _Conn([], b"", b"")
        release = asyncio.Event()
        got = []

        def deliver(frame):
            got.append(frame)
            if frame == b"slow":
                return release.wait()
        push = FramePush.take_over(conn, deliver)
        push.data_received(encode_frame(b"slow") + encode_frame(b"next"))
        await asyncio.sleep(0)
        assert got == [b"slow"] and not conn.writer.transport.reading
        release.set()
        await eventually(lambda: got == [b"slow", b"next"])
        assert conn.writer.transport.reading
        push.eof_received()
        await push.done
    run(go())
