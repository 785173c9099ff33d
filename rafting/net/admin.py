"""The admin RPC: request/response maps over an authenticated connection.

A client (the cluster CLI, the supervisor, a test) dials a node with role
"admin" and the cluster token, then sends request frames; each is a msgpack
map, answered by exactly one response frame, also a map, in order.  What the
maps mean (status, transfer, membership, ...) is the application's business:
the transport hands each request to its `on_admin` callback and sends back
what it returns.  When the callback fails, the response is
`{"error": "<type>: <message>"}` and the connection stays open; a frame that
is not a map closes the connection, like any other protocol error.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from typing import Any, Awaitable, Callable

from rafting.net.settings import NetSettings
from rafting.net.connection import Address, Connection, dial, format_address
from rafting.net.errors import AdminError, FrameError, HandshakeError, ProtocolError
from rafting.net.handshake import ROLE_ADMIN
from rafting.net.packing import pack_map, unpack_map

log = logging.getLogger(__name__)

AdminHandler = Callable[[dict], Awaitable[dict] | dict]


async def serve_admin(conn: Connection, on_admin: AdminHandler) -> None:
    """Answer requests on `conn` until the client hangs up.  Raises
    ProtocolError / FrameError for input that must close the connection.

    The answers to requests that arrived together go out in one write: a
    client with many requests in flight costs one send(2) per batch, not one
    per request.  Answers are held only while the next request is already
    read and answered at once -- never while a handler waits (a proposal
    waiting to be applied): what was answered before is sent first."""
    answers: list[bytes] = []
    try:
        while True:
            if answers and not conn.frames_ready:
                await _flush(conn, answers)
            frame = await conn.read_frame()
            if frame is None:
                return
            request = unpack_map(frame, ProtocolError, "admin request")
            try:
                response: Any = on_admin(request)
                if inspect.isawaitable(response):
                    if answers:
                        await _flush(conn, answers)
                    response = await response
                if not isinstance(response, dict):
                    raise TypeError(f"on_admin returned {type(response).__name__}, not dict")
                answers.append(pack_map(response))
            except ProtocolError:
                raise
            except Exception as e:
                log.exception("admin request %.100r from %s failed", request, conn.peer)
                answers.append(pack_map({"error": f"{type(e).__name__}: {e}"}))
    finally:
        if answers and not conn.writer.transport.is_closing():
            conn.write_frames(answers)  # what was answered before a bad frame still goes out


async def _flush(conn: Connection, answers: list[bytes]) -> None:
    conn.write_frames(answers)
    answers.clear()
    await conn.drain()


class AdminClient:
    """A kept-open admin connection, for callers that poll a node:

        async with AdminClient(addr, cluster_id, token) as c:
            status = await c.request({"op": "status"})
    """

    def __init__(self, addr: Address, cluster_id: str, token: str | bytes,
                 timeout: float = 2.0, config: NetSettings = NetSettings()):
        self.addr = (addr[0], int(addr[1]))
        self.cluster_id = cluster_id
        self.token = token
        self.timeout = timeout
        self.config = config
        self._conn: Connection | None = None

    def _where(self) -> str:
        return f"node at {format_address(self.addr)}"

    async def connect(self) -> None:
        if self._conn is not None:
            return
        try:
            async with asyncio.timeout(self.timeout):
                self._conn, _ = await dial(self.addr, cluster_id=self.cluster_id, token=self.token,
                                           role=ROLE_ADMIN, node_id=None, config=self.config)
        except HandshakeError as e:
            raise AdminError(f"{self._where()}: {e.reason}") from None
        except (OSError, TimeoutError) as e:
            raise AdminError(f"{self._where()} unreachable: {e or type(e).__name__}") from None

    async def request(self, request: dict) -> dict:
        if not isinstance(request, dict):
            raise TypeError("an admin request is a dict")
        await self.connect()
        conn = self._conn
        assert conn is not None
        try:
            async with asyncio.timeout(self.timeout):
                conn.write_frame(pack_map(request))
                await conn.drain()
                frame = await conn.read_frame()
        except (OSError, TimeoutError, FrameError) as e:
            await self.close()
            raise AdminError(f"{self._where()}: request failed: {e or type(e).__name__}") from None
        if frame is None:
            await self.close()
            raise AdminError(f"{self._where()} closed the connection without answering")
        try:
            return unpack_map(frame, ProtocolError, "admin response")
        except ProtocolError as e:
            await self.close()
            raise AdminError(f"{self._where()}: {e}") from None

    async def close(self) -> None:
        if self._conn is not None:
            self._conn.abort()
            self._conn = None

    async def __aenter__(self) -> AdminClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def admin_request(addr: Address, cluster_id: str, token: str | bytes, request: dict,
                        timeout: float = 2.0) -> dict:
    """One request, one response, on a fresh connection.  Raises AdminError."""
    async with AdminClient(addr, cluster_id, token, timeout) as client:
        return await client.request(request)


def admin_request_sync(addr: Address, cluster_id: str, token: str | bytes, request: dict,
                       timeout: float = 2.0) -> dict:
    """`admin_request` for command-line tools (runs its own event loop)."""
    return asyncio.run(admin_request(addr, cluster_id, token, request, timeout))
