"""The outgoing side of a node's connection to one peer (see transport.py).

A node keeps one outgoing connection to each peer it may speak to first,
opened by itself and kept open; a `PeerLink` is that connection with its
queue and the task that connects, writes, hands up what the peer answers
on it (a learner answers its leader there: transport.py) and reconnects.

Loss instead of backpressure.  `send()` never blocks: it appends to a
bounded per-peer queue (bounded in messages and in bytes) that a per-peer
task drains into the socket.  When the queue is full the *oldest* message is
dropped and counted -- Raft tolerates lost messages (§5.3: "if followers
crash or run slowly, or if network packets are lost, the leader retries"),
and the newest ones are those worth delivering to a peer that comes back.  A
paused (SIGSTOPped) peer therefore costs at most one queue plus the socket's
write buffer, never unbounded memory; and all queues together are bounded by
the node-wide budget (budget.py), which trims the slowest learners first.

Failure detection.  The outgoing connection is also read to its EOF: a
crashed peer's kernel closes its sockets at once, and the link's `on_down`
callback (the transport's `on_peer_down(peer)`) lets a follower that just
lost its leader's process pre-vote immediately instead of waiting out an
election timeout.  The link then reconnects with a
short capped backoff (`NetSettings`), so a restarted peer is reachable again
within about `backoff_max`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from rafting.aio import wait_set
from rafting.net.budget import SendBudget
from rafting.net.connection import Address, Connection, dial, format_address
from rafting.net.errors import FrameError, HandshakeError, NetError, ProtocolError
from rafting.net.framing import HEADER
from rafting.net.handshake import ROLE_PEER
from rafting.net.inbound import Deliver, FramePush
from rafting.net.settings import NetSettings

log = logging.getLogger(__name__)

# A connection lost sooner than this after it was made counts as flapping.
_FLAPPING = 1.0  # s


@dataclass(slots=True)
class PeerStats:
    sent: int = 0  # messages written to the socket
    dropped: int = 0  # discarded because the queue was full
    shed: int = 0  # discarded for the node-wide bound (budget.py; counted in `dropped` too)
    blocked: int = 0  # discarded by block()
    connects: int = 0  # outgoing connections established
    queued: int = 0  # messages waiting now
    connected: bool = False


@dataclass(slots=True)
class Dialer:
    """What a link needs to open an authenticated peer connection: who we
    are, the cluster and its token, and the network settings.  It paces
    the attempts (a TCP connect, then a handshake) to the node's learners
    (the transport's `set_shed_first`) to `dials_in_flight` at once, and
    counts every attempt and success.  A new leader of 300 agents that
    dialled all its learners together, or whose redial of a voter waited
    behind them, lost its lead: 3-6 elections a run; paced, and with the
    voters' links never waiting, one (BENCHMARKS.md)."""

    node_id: int
    cluster_id: str
    token: bytes
    config: NetSettings
    dials: int = 0
    connects: int = 0
    _slots: asyncio.Semaphore = field(init=False)

    def __post_init__(self) -> None:
        self._slots = asyncio.Semaphore(self.config.dials_in_flight)

    async def dial(self, peer_id: int, addr: Address, paced: bool = True) -> Connection:
        """`paced=False`: a voter's link, which never waits behind the learners'."""
        async with self._slots if paced else contextlib.nullcontext():
            self.dials += 1
            conn, _ = await dial(addr, cluster_id=self.cluster_id, token=self.token, role=ROLE_PEER,
                                 node_id=self.node_id, expect_node=peer_id, config=self.config)
            self.connects += 1
            return conn


class PeerLink:
    """The outgoing side towards one peer: its queue and the task that
    connects, writes, hands up the peer's answers (`on_frame`) and
    reconnects.  `on_down(peer_id)` is called each time an established
    connection is lost."""

    def __init__(self, dialer: Dialer, peer_id: int, addr: Address, budget: SendBudget,
                 on_down: Callable[[int], None], on_frame: Deliver):
        self.dialer = dialer
        self.config = dialer.config
        self.peer_id = peer_id
        self.addr = addr
        self.where = f"node {peer_id} at {format_address(addr)}"
        self.on_down = on_down
        self.on_frame = on_frame
        self.queue: deque[bytes] = deque()
        self.queued_bytes = 0
        self.budget = budget  # every link's queue counts towards it too
        self.wakeup = asyncio.Event()
        self.stats = PeerStats()
        self.conn: Connection | None = None
        self.closed_by_peer = False  # the last connection closed by its end, or refused since (_why)
        self._refusal: str | None = None
        self._poked = asyncio.Event()
        self.task = asyncio.create_task(self._run(), name=f"rafting.net link {dialer.node_id}->{peer_id}")

    def enqueue(self, payload: bytes) -> bool:
        cfg = self.config
        n = len(payload)
        budget = self.budget
        if n > cfg.queue_bytes or n > budget.limit:
            self.stats.dropped += 1
            return False
        q = self.queue
        conn = self.conn
        if not q and conn is not None and conn.write_now(payload, cfg.batch_bytes):
            # Fast path: nothing waiting and the socket keeps up -- written now
            # instead of waking the pump a turn of the loop later.
            self.stats.sent += 1
            return True
        while q and (len(q) >= cfg.queue_messages or self.queued_bytes + n > cfg.queue_bytes):
            self._forget(len(q.popleft()))
            self.stats.dropped += 1
        q.append(payload)
        self.queued_bytes += n
        budget.queued += n
        if budget.queued > budget.limit:
            budget.shed()
        self.wakeup.set()
        return True

    def shed_oldest(self) -> None:
        """Drop the oldest queued message for the node-wide bound (budget.py)."""
        self._forget(len(self.queue.popleft()))
        self.stats.dropped += 1
        self.stats.shed += 1

    def _forget(self, n: int) -> None:
        """`n` bytes left the queue (written, dropped or discarded)."""
        self.queued_bytes -= n
        self.budget.queued -= n

    def discard_queue(self) -> None:
        self.stats.blocked += len(self.queue)
        self.queue.clear()
        self._forget(self.queued_bytes)

    def poke(self) -> None:
        """The peer just dialled us, so it is up: stop waiting out a backoff."""
        self._poked.set()

    async def _pause(self, seconds: float) -> None:
        self._poked.clear()
        await wait_set(self._poked, seconds)

    def stop(self) -> asyncio.Task:
        self.queue.clear()  # what waits for a peer we no longer send to is no longer ours to hold
        self._forget(self.queued_bytes)
        self.task.cancel()
        if self.conn is not None:
            self.conn.abort()
        return self.task

    async def _run(self) -> None:
        cfg = self.config
        backoff = cfg.backoff_min
        while True:
            try:
                conn = await self.dialer.dial(self.peer_id, self.addr, paced=self.peer_id in self.budget.shed_first)
            except HandshakeError as e:
                # Misconfiguration, not a restart: say so once, retry slowly.
                level = logging.WARNING if e.reason != self._refusal else logging.DEBUG
                log.log(level, "cannot connect to %s: %s", self.where, e.reason)
                self._refusal = e.reason
                await asyncio.sleep(cfg.refused_backoff)
                continue
            except (OSError, TimeoutError, NetError, MemoryError) as e:
                # Out of descriptors (EMFILE) or memory is as transient here as a refused connect.
                log.debug("cannot connect to %s: %s", self.where, e or type(e).__name__)
                self.closed_by_peer = isinstance(e, ConnectionRefusedError)  # nobody listens there
                await self._pause(backoff)
                backoff = min(backoff * 2, cfg.backoff_max)
                continue
            if self._refusal is not None:
                log.info("connected to %s after refusals", self.where)
            self._refusal = None
            connected_at = asyncio.get_running_loop().time()
            self.conn = conn
            self.stats.connects += 1
            self.stats.connected = True
            log.debug("connected to %s", self.where)
            try:
                reason = await self._pump(conn)
            except MemoryError:
                reason = "out of memory"
            finally:
                self.conn = None
                self.stats.connected = False
                conn.abort()
            log.info("lost connection to %s: %s", self.where, reason)
            self.on_down(self.peer_id)
            if asyncio.get_running_loop().time() - connected_at < _FLAPPING:
                # Accepted, then dropped at once: back off rather than spin.
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, cfg.backoff_max)
            else:
                # Reconnect at once: a restarted peer may already be back.
                backoff = cfg.backoff_min

    async def _pump(self, conn: Connection) -> str:
        """Write queued messages, and hand up what the peer answers on this
        connection, until it is lost; say why."""
        self.closed_by_peer = False
        watch = FramePush.take_over(conn, self.on_frame).done

        def lost(_: asyncio.Future) -> None:
            conn.abort()
            self.wakeup.set()

        watch.add_done_callback(lost)
        q = self.queue
        try:
            while not watch.done():
                if not q:
                    self.wakeup.clear()
                    await self.wakeup.wait()
                    continue
                self._write_batch(conn)
                await conn.drain()
        except (OSError, RuntimeError) as e:
            # RuntimeError: uvloop's word for a write to a transport already
            # closed (the peer reset the connection before it was read); it
            # used to end the link's task, and the peer was never dialled again.
            if not watch.done():
                self.closed_by_peer = isinstance(e, (ConnectionResetError, BrokenPipeError))
                return f"write failed: {e or type(e).__name__}"
        finally:
            watch.remove_done_callback(lost)
            if not watch.done():
                watch.cancel()
        return self._why(watch)

    def _write_batch(self, conn: Connection) -> None:
        """Write up to `batch_bytes` of the queue in one write.  Not inline in
        `_pump`: its frame then waits, once the queue is empty, for as long as
        `enqueue`'s fast path carries every message -- and held its last batch
        all that time (a 300-agent leader kept its learners' catch-up batches,
        138 of ~300 KB: 43 MiB)."""
        q, pack, batch_bytes = self.queue, HEADER.pack, self.config.batch_bytes
        chunks: list[bytes] = []
        size = 0
        while q and size < batch_bytes:
            p = q.popleft()
            chunks.append(pack(len(p)))
            chunks.append(p)
            size += len(p)
        self._forget(size)
        conn.writer.write(b"".join(chunks))
        self.stats.sent += len(chunks) // 2

    def _why(self, read: asyncio.Future) -> str:
        """Why reading the connection ended.  `closed_by_peer` says whether
        its end closed it (EOF, reset) rather than it stalling here or
        being cut (Transport.closed_by_peer)."""
        if read.cancelled():
            return "cancelled"
        e = read.exception()
        if e is None:
            self.closed_by_peer = True
            return "closed by peer"
        if isinstance(e, FrameError):
            return f"bad frame from peer: {e}"
        if isinstance(e, ProtocolError):
            return f"bad message from peer: {e}"
        if isinstance(e, OSError):
            self.closed_by_peer = isinstance(e, ConnectionResetError)
            return f"{e or type(e).__name__}"
        log.error("closed connection to %s: unexpected error", self.where, exc_info=e)
        return f"unexpected error: {e!r}"
