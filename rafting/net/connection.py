"""One TCP connection seen as a channel of frames, and how to open one.

`Connection` wraps an asyncio stream pair with a `FrameDecoder`: frames that
arrive together are queued, so bytes that follow the handshake in the same
read are kept for whoever reads next.  The decoder starts with the small
handshake limit; `authenticated()` raises it to the configured maximum, so an
unauthenticated stranger can never make a node buffer more than ~1 KiB.

`dial()` is the one way out of a node: TCP connect with a timeout,
TCP_NODELAY (Raft's messages are small and latency-bound, Nagle would add
up to 40 ms per round trip), TCP_USER_TIMEOUT (a connection stalled by a
partition is closed rather than left to TCP's doubling retransmission delay:
rafting/net/settings.py), and the client side of the handshake.  Both the
transport's peer links and the admin client use it.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from collections import deque

from rafting.net.settings import NetSettings
from rafting.net.errors import FrameError
from rafting.net.framing import HEADER, FrameDecoder, encode_frame
from rafting.net.handshake import HANDSHAKE_MAX_FRAME_SIZE, client_handshake

log = logging.getLogger(__name__)

Address = tuple[str, int]


def as_address(addr: Address) -> Address:
    """`addr` as (str host, int port): what a configuration or a socket gave."""
    host, port = addr
    return (str(host), int(port))


def format_address(addr: object) -> str:
    if isinstance(addr, tuple) and len(addr) >= 2:
        host, port = addr[0], addr[1]
        return f"[{host}]:{port}" if ":" in str(host) else f"{host}:{port}"
    return str(addr)


def set_nodelay(writer: asyncio.StreamWriter) -> None:
    sock = writer.get_extra_info("socket")
    if sock is None:
        return
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except (OSError, AttributeError):  # not TCP, or a loop's socket stand-in without it
        pass


def set_stall_timeout(writer: asyncio.StreamWriter, seconds: float) -> None:
    """Close the connection when sent data stays unacknowledged `seconds`
    (Linux TCP_USER_TIMEOUT; nothing where the option does not exist)."""
    sock = writer.get_extra_info("socket")
    option = getattr(socket, "TCP_USER_TIMEOUT", None)
    if sock is None or option is None or seconds <= 0:
        return
    try:
        sock.setsockopt(socket.IPPROTO_TCP, option, int(seconds * 1000))
    except (OSError, AttributeError):
        pass


class Connection:
    __slots__ = ("reader", "writer", "decoder", "peer", "_frames", "_chunk", "_max_frame")

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 config: NetSettings = NetSettings()):
        self.reader = reader
        self.writer = writer
        self.decoder = FrameDecoder(min(HANDSHAKE_MAX_FRAME_SIZE, config.max_frame_size))
        self.peer = format_address(writer.get_extra_info("peername"))
        self._frames: deque[bytes] = deque()
        self._chunk = config.read_chunk
        self._max_frame = config.max_frame_size

    def authenticated(self) -> None:
        self.decoder.max_frame_size = self._max_frame

    def take_buffered(self) -> tuple[list[bytes], bytes, bool]:
        """For a protocol taking the connection over (rafting/net/inbound.py):
        the frames decoded and not yet read, the bytes the stream reader
        holds that were not decoded yet, and whether it has seen EOF.  The
        reader is left empty.  (asyncio's StreamReader has no public way to
        take its buffer; `_buffer` is its bytearray in every CPython since
        3.4.)"""
        frames = list(self._frames)
        self._frames.clear()
        buffer = getattr(self.reader, "_buffer", None)
        unread = bytes(buffer) if buffer else b""
        if buffer:
            buffer.clear()
        return frames, unread, self.reader.at_eof()  # with its buffer taken: has it seen EOF

    async def read_frame(self) -> bytes | None:
        """The next frame; None at a clean end of stream.  Raises FrameError
        for a bad or truncated frame, OSError for a broken connection."""
        while not self._frames:
            if self.decoder.failed is not None:
                raise self.decoder.failed
            data = await self.reader.read(self._chunk)
            if not data:
                if self.decoder.buffered:
                    raise FrameError(
                        f"connection closed in the middle of a frame "
                        f"({self.decoder.buffered} bytes of it received)")
                return None
            self._frames.extend(self.decoder.feed(data))
        return self._frames.popleft()

    @property
    def frames_ready(self) -> bool:
        """Whether the next `read_frame` returns a frame already decoded."""
        return bool(self._frames)

    def write_frame(self, payload: bytes) -> None:
        self.writer.write(encode_frame(payload, self._max_frame))

    def write_frames(self, payloads: list[bytes]) -> None:
        """Several frames in one write (one send(2) when the socket keeps up)."""
        limit = self._max_frame
        self.writer.write(b"".join([encode_frame(p, limit) for p in payloads]))

    def write_raw(self, data: bytes) -> None:
        self.writer.write(data)

    def write_now(self, payload: bytes, limit: int) -> bool:
        """Write one frame at once if the socket takes it with at most
        `limit` bytes left unsent; False (nothing written) otherwise.  The
        caller checked the payload's size."""
        transport = self.writer.transport
        n = len(payload)
        if transport.is_closing() or transport.get_write_buffer_size() + n > limit:
            return False
        transport.write(HEADER.pack(n) + payload)
        return True

    async def drain(self) -> None:
        await self.writer.drain()

    def close(self) -> None:
        """Hang up, flushing what is already written (e.g. a reject frame)."""
        self.writer.close()

    def abort(self) -> None:
        """Hang up now, discarding anything unsent: used for connections that
        are broken, hostile, or to a peer that is not reading."""
        self.writer.transport.abort()


async def dial(addr: Address, *, cluster_id: str, token: str | bytes, role: str,
               node_id: int | None, expect_node: int | None = None,
               config: NetSettings = NetSettings()) -> tuple[Connection, int]:
    """Connect to `addr` and authenticate.  Returns the connection and the
    server's node id.  Raises OSError / TimeoutError (unreachable),
    HandshakeError (refused or failed the proof)."""
    host, port = addr
    async with asyncio.timeout(config.connect_timeout):
        reader, writer = await asyncio.open_connection(host, port, limit=config.read_chunk)
    conn = Connection(reader, writer, config)
    try:
        set_nodelay(writer)
        set_stall_timeout(writer, config.stall_timeout)
        async with asyncio.timeout(config.handshake_timeout):
            server = await client_handshake(conn, cluster_id=cluster_id, token=token, role=role,
                                            node_id=node_id, expect_node=expect_node)
    except BaseException:
        conn.abort()
        raise
    conn.authenticated()
    return conn, server
