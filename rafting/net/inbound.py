"""The receiving side of a peer's connection once it has authenticated:
frames handed up from the socket's own read callback.

The handshake reads a connection as a stream (`Connection.read_frame`, a
task awaiting each frame).  After it, a peer's connection carries nothing
but Raft messages, and every one of them went through a task wake-up and a
turn of the event loop before the node saw it -- on each hop of every
commit (the proposal's AppendEntries at each follower, their answers at the
leader).  `FramePush` takes the connection over instead: the transport's
`data_received` decodes and delivers each frame at once, so the messages of
one read are all stepped in that callback, and the Ready the node schedules
for them runs in the same turn of the loop.

The connection may be written to meanwhile (a link's own connection, which
its peer answers on): writing's flow control stays with the stream
protocol taken over, so the writer's `drain()` works as before.

A handler that returns an awaitable (a test's slow consumer) pauses reading
until it is done, so frames are still delivered one at a time and in order,
and a peer that is not read from is held back by TCP, as before.  The
connection ends -- `done` resolves -- at EOF once every frame is delivered,
or with the error that must close it (a bad frame, a payload the handler
refused with ProtocolError, a lost connection), which the transport reports
as it always has.
"""

from __future__ import annotations

import asyncio
import inspect
from collections import deque
from typing import Any, Callable

from rafting.net.connection import Connection
from rafting.net.errors import FrameError

Deliver = Callable[[bytes], Any]


class FramePush(asyncio.Protocol):
    def __init__(self, transport: asyncio.Transport, conn: Connection, deliver: Deliver) -> None:
        self._transport = transport
        # The stream protocol it replaces still serves the connection's writer:
        # its flow control is what `drain()` waits on (a link writes here too).
        self._stream = transport.get_protocol()
        self._decoder = conn.decoder
        self._deliver = deliver
        self._backlog: deque[bytes] = deque()
        self._waiting: asyncio.Future[Any] | None = None
        self._eof = False
        self.done: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    @classmethod
    def take_over(cls, conn: Connection, deliver: Deliver) -> FramePush:
        """Deliver every frame `conn` brings from now on, starting with
        those it has already read (decoded, or still bytes)."""
        transport = conn.writer.transport
        frames, unread, eof = conn.take_buffered()
        push = cls(transport, conn, deliver)
        transport.set_protocol(push)
        if not transport.is_reading():  # the stream reader had paused it (its buffer was full)
            transport.resume_reading()
        push._backlog.extend(frames)
        push._eof = eof
        if unread:
            push.data_received(unread)
        else:
            push._drain()
        return push

    # --- the transport's callbacks -------------------------------------------------

    def data_received(self, data: bytes) -> None:
        if self.done.done():
            return
        try:
            self._backlog.extend(self._decoder.feed(data))
        except (FrameError, MemoryError) as exc:
            self._end(exc)
            return
        self._drain()

    def eof_received(self) -> bool:
        self._eof = True
        self._drain()
        return True  # the transport (rafting/net/transport.py) closes it

    def pause_writing(self) -> None:
        self._stream.pause_writing()

    def resume_writing(self) -> None:
        self._stream.resume_writing()

    def connection_lost(self, exc: Exception | None) -> None:
        self._stream.connection_lost(exc)  # wakes a writer waiting in drain()
        if exc is not None:
            self._end(exc)
            return
        self._eof = True  # closed (by us, say): what was read is still delivered
        self._drain()

    # --- delivering -----------------------------------------------------------------

    def _drain(self) -> None:
        while self._backlog and self._waiting is None:
            if self.done.done():
                return
            frame = self._backlog.popleft()
            try:
                result = self._deliver(frame)
            except Exception as exc:
                self._end(exc)
                return
            if result is not None and inspect.isawaitable(result):
                self._transport.pause_reading()
                self._waiting = asyncio.ensure_future(result)
                self._waiting.add_done_callback(self._resume)
                return
        if self._waiting is None:
            if self._decoder.failed is not None:
                self._end(self._decoder.failed)  # after the frames that preceded the bad length
            elif self._eof and self._decoder.buffered:
                self._end(FrameError(f"connection closed in the middle of a frame "
                                     f"({self._decoder.buffered} bytes of it received)"))
            elif self._eof:
                self._end(None)

    def _resume(self, waited: asyncio.Future[Any]) -> None:
        self._waiting = None
        if self.done.done():
            return
        if waited.cancelled():
            self._end(None)
            return
        exc = waited.exception()
        if exc is not None:
            self._end(exc)
            return
        if not self._transport.is_closing():
            self._transport.resume_reading()
        self._drain()

    def _end(self, exc: BaseException | None) -> None:
        if self.done.done():
            return
        if exc is None:
            self.done.set_result(None)
        else:
            self.done.set_exception(exc)
