"""The accepting side of a node: admission of connections that have not
authenticated yet.

Until its handshake is done a connection is a stranger's, and strangers are
admitted within bounds, so that no number of them can stop a node:

- at most `max_unauthenticated` in all and `max_unauthenticated_per_host`
  from one source address; past the total the listener stops accepting (the
  kernel's backlog holds the rest, nothing is lost), past the per-source
  bound it closes the newcomer at once;
- each gets `handshake_timeout` to prove the token, then it is closed (the
  transport enforces the deadline);
- a connection is accepted only while `fd_reserve` descriptors stay free for
  storage (rafting/net/limits.py);
- an accept() that fails for want of descriptors or memory (EMFILE, ENFILE,
  ENOBUFS, ENOMEM), or a MemoryError anywhere on a connection, sheds the
  oldest strangers and pauses accepting for `accept_backoff`; the node goes
  on.  Nothing of this reaches storage.

The listener runs its own accept loop over non-blocking sockets
(`loop.sock_accept`) rather than `asyncio.start_server`, so that it decides
when to accept: a stream server accepts whatever is ready, and on EMFILE
uvloop (libuv) silently accepts-and-closes the backlog while asyncio's
default loop logs an error for every failed accept.

A flood is logged as one summary line a second at most, with its counts.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import socket
from typing import Awaitable, Callable

from rafting.aio import wait_set
from rafting.net.settings import NetSettings
from rafting.net.limits import RESOURCE_ERRNOS, headroom, nofile_limit

log = logging.getLogger(__name__)

_SUMMARY_EVERY = 1.0  # s between flood summary lines
_POLL = 0.05  # s between looks at the descriptor headroom while paused
_BACKLOG = 128
_TRANSIENT = frozenset({errno.ECONNABORTED, errno.EPROTO, errno.EINTR, errno.EAGAIN, errno.EPERM})


class Admission:
    """One accepted connection that has not authenticated yet."""

    __slots__ = ("host", "since", "transport", "shed", "done")

    def __init__(self, host: str, since: float) -> None:
        self.host = host
        self.since = since
        self.transport: asyncio.BaseTransport | None = None
        self.shed = False  # closed by the listener to make room (not the peer's fault)
        self.done = False


Handler = Callable[[asyncio.StreamReader, asyncio.StreamWriter, Admission], Awaitable[None]]


def listen_sockets(host: str, port: int) -> list[socket.socket]:
    """Bound, listening, non-blocking sockets for every address of `host`."""
    infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    socks: list[socket.socket] = []
    seen = set()
    try:
        for family, type_, proto, _, addr in infos:
            if (family, addr) in seen:
                continue
            seen.add((family, addr))
            s = socket.socket(family, type_, proto)
            socks.append(s)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            s.bind(addr)
            s.listen(_BACKLOG)
            s.setblocking(False)
    except BaseException:
        for s in socks:
            s.close()
        raise
    return socks


class Listener:
    def __init__(self, config: NetSettings, handle: Handler, name: str) -> None:
        self.config = config
        self._handle = handle
        self.name = name
        self._socks: list[socket.socket] = []
        self._loops: list[asyncio.Task] = []
        self._handlers: set[asyncio.Task] = set()
        self._pending: dict[Admission, None] = {}  # insertion order: oldest first
        self._by_host: dict[str, int] = {}
        self._slot = asyncio.Event()
        self.counters = {"accepted": 0, "shed_per_source": 0, "shed_for_room": 0, "timed_out": 0,
                         "out_of_resources": 0, "paused_for_descriptors": 0}
        self._reported = dict(self.counters)
        self._last_summary = -_SUMMARY_EVERY
        self._flush: asyncio.TimerHandle | None = None
        self._why = ""

    # ------------------------------------------------------------ lifecycle

    def start(self, host: str, port: int) -> tuple:
        """Bind and start accepting; returns the first bound address.
        Raises OSError (busy port, address not local)."""
        self._socks = listen_sockets(host, port)
        for s in self._socks:
            self._loops.append(asyncio.create_task(self._accept_loop(s), name=f"{self.name} accept"))
        limit = nofile_limit()
        log.debug("%s: open-file limit %s, %d kept for storage", self.name, limit, self.config.fd_reserve)
        return self._socks[0].getsockname()[:2]

    def close(self) -> list[asyncio.Task]:
        for task in self._loops:
            task.cancel()
        for s in self._socks:
            s.close()
        if self._flush is not None:
            self._flush.cancel()
        self._summarize(force=True)
        return list(self._loops)

    @property
    def handlers(self) -> set[asyncio.Task]:
        return self._handlers

    @property
    def unauthenticated(self) -> int:
        return len(self._pending)

    # ------------------------------------------------------------ admission

    def admitted(self, adm: Admission) -> None:
        """The connection authenticated (or ended): it no longer counts."""
        if adm.done:
            return
        adm.done = True
        self._pending.pop(adm, None)
        n = self._by_host.get(adm.host, 0) - 1
        if n > 0:
            self._by_host[adm.host] = n
        else:
            self._by_host.pop(adm.host, None)
        self._slot.set()

    def timed_out(self, why: str) -> None:
        self._note("timed_out", why)

    def exhausted(self, why: str, shed: int | None = None) -> None:
        """Out of descriptors or memory: close the oldest strangers."""
        self._note("out_of_resources", why)
        for adm in list(self._pending)[: self.config.shed_batch if shed is None else shed]:
            adm.shed = True
            if adm.transport is not None:
                adm.transport.abort()
            self.counters["shed_for_room"] += 1

    async def _room(self) -> None:
        cfg = self.config
        while True:
            if len(self._pending) < cfg.max_unauthenticated:
                room = headroom(cfg.fd_reserve)
                if room is None or room > 0:
                    return
                self._note("paused_for_descriptors", f"{cfg.fd_reserve} descriptors kept for storage")
            self._slot.clear()
            await wait_set(self._slot, _POLL)

    async def _accept_loop(self, lsock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        cfg = self.config
        while True:
            await self._room()
            try:
                sock, addr = await loop.sock_accept(lsock)
            except OSError as e:
                if e.errno in RESOURCE_ERRNOS:
                    self.exhausted(f"accept: {e.strerror or e}")
                elif e.errno not in _TRANSIENT:
                    log.warning("%s: accept failed: %s", self.name, e)
                else:
                    continue
                await asyncio.sleep(cfg.accept_backoff)
                continue
            except MemoryError:
                self.exhausted("accept: out of memory")
                await asyncio.sleep(cfg.accept_backoff)
                continue
            host = str(addr[0]) if isinstance(addr, tuple) and addr else str(addr)
            if self._by_host.get(host, 0) >= cfg.max_unauthenticated_per_host:
                sock.close()
                self._note("shed_per_source", f"more than {cfg.max_unauthenticated_per_host} from {host} "
                                              "awaiting their handshake")
                continue
            self.counters["accepted"] += 1
            adm = Admission(host, loop.time())
            self._pending[adm] = None
            self._by_host[host] = self._by_host.get(host, 0) + 1
            task = asyncio.create_task(self._serve(sock, adm))
            self._handlers.add(task)
            task.add_done_callback(self._handlers.discard)

    async def _serve(self, sock: socket.socket, adm: Admission) -> None:
        loop = asyncio.get_running_loop()
        try:
            try:
                reader = asyncio.StreamReader(limit=self.config.read_chunk)
                protocol = asyncio.StreamReaderProtocol(reader)
                transport, _ = await loop.connect_accepted_socket(lambda: protocol, sock)
                writer = asyncio.StreamWriter(transport, protocol, reader, loop)
            except (OSError, MemoryError) as e:
                sock.close()
                if isinstance(e, MemoryError) or e.errno in RESOURCE_ERRNOS:
                    self.exhausted(f"setting up a connection: {type(e).__name__}")
                return
            adm.transport = transport
            if adm.shed:  # shed while it was being set up
                transport.abort()
                return
            await self._handle(reader, writer, adm)
        except asyncio.CancelledError:
            pass  # only close() cancels a handler
        finally:
            self.admitted(adm)

    # ------------------------------------------------------------ telling

    def _note(self, counter: str, why: str) -> None:
        self.counters[counter] += 1
        self._why = why
        self._summarize()

    def _summarize(self, force: bool = False) -> None:
        try:
            now = asyncio.get_running_loop().time()
        except RuntimeError:
            now = self._last_summary + _SUMMARY_EVERY
        if not force and now - self._last_summary < _SUMMARY_EVERY:
            if self._flush is None:  # say it later, or the end of a flood goes untold
                self._flush = asyncio.get_running_loop().call_later(_SUMMARY_EVERY, self._flushed)
            return
        delta = {k: v - self._reported[k] for k, v in self.counters.items()}
        if not any(v for k, v in delta.items() if k != "accepted"):
            return
        self._last_summary = now
        self._reported = dict(self.counters)
        log.warning("%s: shedding connections (%s): %s in the last period; since start %s; "
                    "%d awaiting their handshake", self.name, self._why,
                    _counts(delta), _counts(self.counters), len(self._pending))


    def _flushed(self) -> None:
        self._flush = None
        self._summarize()


def _counts(c: dict[str, int]) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c.items() if v) or "none"
