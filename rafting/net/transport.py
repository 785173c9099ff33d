"""The TCP transport of one node: authenticated, framed, lossy by design.

Topology.  Every node keeps exactly one *outgoing* connection to each peer,
opened by itself, kept open, and used only for sending; whatever a peer sends
us arrives on the peer's own outgoing connection, which is *incoming* here.
So each pair of nodes shares two TCP connections, one per direction.  That is
simple and symmetric: no tie-breaking over who dials whom, no connection
shared by two writers, and a receive path that is just "read frames, hand
them up".  The peer id of an incoming connection comes from its handshake,
which is why Raft messages carry no sender field.  Any node that proves the
cluster token is heard, known peer or not (a joining node, a removed one):
what to make of its messages is Raft's decision, not the transport's.

Loss instead of backpressure.  `send()` never blocks: it appends to a
bounded per-peer queue (bounded in messages and in bytes) that a per-peer
task drains into the socket.  When the queue is full the *oldest* message is
dropped and counted -- Raft tolerates lost messages (§5.3: "if followers
crash or run slowly, or if network packets are lost, the leader retries"),
and the newest ones are those worth delivering to a peer that comes back.  A
paused (SIGSTOPped) peer therefore costs at most one queue plus the socket's
write buffer, never unbounded memory.

Failure detection.  The outgoing connection is also watched for EOF: a
crashed peer's kernel closes its sockets at once, and `on_peer_down(peer)`
lets a follower that just lost its leader's process pre-vote immediately
instead of waiting out an election timeout.  The link then reconnects with a
short capped backoff (`NetSettings`), so a restarted peer is reachable again
within about `backoff_max`.

Chaos.  `block(peers)` silently drops all traffic to and from those peers
while keeping the connections open, as a network partition does (a
partition closes nothing, so it does not call `on_peer_down`); `heal()`
ends it.

Bad input -- garbage, an oversized or truncated frame, a failed handshake,
a payload `on_message` rejects with `ProtocolError` -- closes the one
connection that carried it with a single log line; the node keeps serving.
Connections that have not authenticated are admitted within bounds, and a
want of descriptors or memory on the network side sheds connections instead
of reaching storage (rafting/net/listener.py).
All methods are to be called from the event loop's thread.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, Awaitable, Callable, Iterable, Mapping

from rafting.aio import wait_set
from rafting.net.admin import AdminHandler, serve_admin
from rafting.net.settings import NetSettings
from rafting.net.connection import Address, Connection, dial, format_address, set_nodelay
from rafting.net.errors import BindError, FrameError, HandshakeError, NetError, ProtocolError
from rafting.net.framing import HEADER
from rafting.net.handshake import ROLE_ADMIN, ROLE_PEER, server_handshake
from rafting.net.listener import Admission, Listener

log = logging.getLogger(__name__)

# A connection lost sooner than this after it was made counts as flapping.
_FLAPPING = 1.0  # s

MessageHandler = Callable[[int, bytes], Awaitable[None] | None]
PeerDownHandler = Callable[[int], Awaitable[None] | None]


@dataclass(slots=True)
class PeerStats:
    sent: int = 0  # messages written to the socket
    dropped: int = 0  # discarded because the queue was full
    blocked: int = 0  # discarded by block()
    connects: int = 0  # outgoing connections established
    queued: int = 0  # messages waiting now
    connected: bool = False


def _address(addr: Address) -> Address:
    host, port = addr
    return (str(host), int(port))


class _PeerLink:
    """The outgoing side towards one peer: its queue and the task that
    connects, writes, watches for EOF and reconnects."""

    def __init__(self, transport: Transport, peer_id: int, addr: Address):
        self.t = transport
        self.peer_id = peer_id
        self.addr = addr
        self.where = f"node {peer_id} at {format_address(addr)}"
        self.queue: deque[bytes] = deque()
        self.queued_bytes = 0
        self.wakeup = asyncio.Event()
        self.stats = PeerStats()
        self.conn: Connection | None = None
        self._refusal: str | None = None
        self._poked = asyncio.Event()
        self.task = asyncio.create_task(self._run(), name=f"rafting.net link {transport.node_id}->{peer_id}")

    def enqueue(self, payload: bytes) -> bool:
        cfg = self.t.config
        n = len(payload)
        if n > cfg.queue_bytes:
            self.stats.dropped += 1
            return False
        q = self.queue
        conn = self.conn
        if not q and conn is not None:
            # Fast path: nothing waiting and the socket keeps up -- write now
            # instead of waking the pump a turn of the loop later.
            transport = conn.writer.transport
            if not transport.is_closing() and transport.get_write_buffer_size() + n <= cfg.batch_bytes:
                conn.writer.write(HEADER.pack(n) + payload)
                self.stats.sent += 1
                return True
        while q and (len(q) >= cfg.queue_messages or self.queued_bytes + n > cfg.queue_bytes):
            self.queued_bytes -= len(q.popleft())
            self.stats.dropped += 1
        q.append(payload)
        self.queued_bytes += n
        self.wakeup.set()
        return True

    def discard_queue(self) -> None:
        self.stats.blocked += len(self.queue)
        self.queue.clear()
        self.queued_bytes = 0

    def poke(self) -> None:
        """The peer just dialled us, so it is up: stop waiting out a backoff."""
        self._poked.set()

    async def _pause(self, seconds: float) -> None:
        self._poked.clear()
        await wait_set(self._poked, seconds)

    def stop(self) -> asyncio.Task:
        self.task.cancel()
        if self.conn is not None:
            self.conn.abort()
        return self.task

    async def _run(self) -> None:
        cfg = self.t.config
        backoff = cfg.backoff_min
        while True:
            try:
                conn, _ = await dial(self.addr, cluster_id=self.t.cluster_id, token=self.t.token,
                                     role=ROLE_PEER, node_id=self.t.node_id,
                                     expect_node=self.peer_id, config=cfg)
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
            self.t._peer_down(self.peer_id)
            if asyncio.get_running_loop().time() - connected_at < _FLAPPING:
                # Accepted, then dropped at once: back off rather than spin.
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, cfg.backoff_max)
            else:
                # Reconnect at once: a restarted peer may already be back.
                backoff = cfg.backoff_min

    async def _pump(self, conn: Connection) -> str:
        """Write queued messages until the connection is lost; say why."""
        watch = asyncio.create_task(self._watch(conn))

        def lost(_: asyncio.Task) -> None:
            conn.abort()
            self.wakeup.set()

        watch.add_done_callback(lost)
        batch_bytes = self.t.config.batch_bytes
        q = self.queue
        pack = HEADER.pack
        try:
            while not watch.done():
                if not q:
                    self.wakeup.clear()
                    await self.wakeup.wait()
                    continue
                chunks: list[bytes] = []
                size = 0
                while q and size < batch_bytes:
                    p = q.popleft()
                    chunks.append(pack(len(p)))
                    chunks.append(p)
                    size += len(p)
                self.queued_bytes -= size
                conn.writer.write(b"".join(chunks))
                self.stats.sent += len(chunks) // 2
                await conn.drain()
        except OSError as e:
            if not watch.done():
                return f"write failed: {e or type(e).__name__}"
        finally:
            watch.remove_done_callback(lost)
            watch.cancel()
        try:
            return watch.result()
        except asyncio.CancelledError:
            return "cancelled"

    async def _watch(self, conn: Connection) -> str:
        """Nothing is ever sent back on an outgoing connection after the
        handshake, so a read returns only at EOF -- the peer is gone."""
        try:
            frame = await conn.read_frame()
        except FrameError as e:
            return f"bad frame from peer: {e}"
        except OSError as e:
            return f"{e or type(e).__name__}"
        if frame is None:
            return "closed by peer"
        return "peer sent data on a send-only connection"


class Transport:
    """The network endpoint of one node.  See the module docstring."""

    def __init__(self, node_id: int, listen: Address, peers: Mapping[int, Address],
                 cluster_id: str, token: str | bytes,
                 on_message: MessageHandler,
                 on_admin: AdminHandler | None = None,
                 on_peer_down: PeerDownHandler | None = None,
                 *, config: NetSettings = NetSettings()):
        if isinstance(token, str):
            token = token.encode()
        if not token:
            raise ValueError("the cluster token must not be empty")
        self.node_id = node_id
        self.listen = _address(listen)
        self.cluster_id = cluster_id
        self.token = bytes(token)
        self.config = config
        self._on_message = on_message
        self._on_admin = on_admin
        self._on_peer_down = on_peer_down
        self._peers: dict[int, Address] = {}
        self._links: dict[int, _PeerLink] = {}
        self._incoming: dict[int, Connection] = {}
        self._background: set[asyncio.Task] = set()
        self._blocked: set[int] = set()
        self._listener = Listener(config, self._accept, f"node {node_id}")
        self._started = False
        self._closed = False
        self.address: Address | None = None  # the bound address, once started
        self.counters = {"received": 0, "blocked_in": 0, "refused": 0, "closed_bad": 0,
                         "unknown_peer": 0}
        self.set_peers(peers)

    # ------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        host, port = self.listen
        try:
            bound = self._listener.start(host, port)
        except OSError as e:
            raise BindError(
                f"node {self.node_id} cannot listen on {format_address(self.listen)}: "
                f"{e.strerror or e}") from e
        self._started = True
        self.address = _address(bound)
        log.info("node %d listening on %s", self.node_id, format_address(self.address))
        for peer_id, addr in self._peers.items():
            self._links[peer_id] = _PeerLink(self, peer_id, addr)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        tasks = self._listener.close() if self._started else []
        tasks += [link.stop() for link in self._links.values()]
        self._links.clear()
        for conn in self._incoming.values():
            conn.abort()
        for task in self._listener.handlers | self._background:
            task.cancel()
            tasks.append(task)
        await asyncio.gather(*tasks, return_exceptions=True)
        log.info("node %d transport closed", self.node_id)

    async def __aenter__(self) -> Transport:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------ sending

    def send(self, peer_id: int, payload: bytes) -> bool:
        """Queue `payload` (bytes, not to be mutated afterwards) for
        `peer_id`; never blocks.  False when dropped at once (unknown peer,
        blocked, transport not started).  Raises FrameError for a payload
        larger than the maximum frame size (a bug of the caller)."""
        link = self._links.get(peer_id)
        if link is None:
            self.counters["unknown_peer"] += 1
            return False
        if len(payload) > self.config.max_frame_size:
            raise FrameError(f"payload of {len(payload)} bytes exceeds the maximum frame size "
                             f"{self.config.max_frame_size}")
        if peer_id in self._blocked:
            link.stats.blocked += 1
            return False
        try:
            return link.enqueue(payload)
        except MemoryError:  # lost like any message the queue drops; Raft retries
            link.stats.dropped += 1
            log.error("out of memory queueing a message for node %d; dropped it", peer_id)
            return False

    # ------------------------------------------------------------ membership

    @property
    def peers(self) -> dict[int, Address]:
        return dict(self._peers)

    def set_peers(self, peers: Mapping[int, Address]) -> None:
        """Make the peer set exactly `peers` (this node's own id is ignored,
        so a whole configuration can be passed)."""
        wanted = {pid: _address(a) for pid, a in peers.items() if pid != self.node_id}
        for pid in list(self._peers):
            if pid not in wanted:
                self.remove_peer(pid)
        for pid, addr in wanted.items():
            self.add_peer(pid, addr)

    def add_peer(self, peer_id: int, addr: Address) -> None:
        if peer_id == self.node_id or self._closed:
            return
        addr = _address(addr)
        if self._peers.get(peer_id) == addr:
            return
        if peer_id in self._peers:
            self.remove_peer(peer_id)
        self._peers[peer_id] = addr
        if self._started:
            self._links[peer_id] = _PeerLink(self, peer_id, addr)

    def remove_peer(self, peer_id: int) -> None:
        """Stop sending to `peer_id` and drop its queue.  Its messages are
        still received if it keeps connecting (e.g. a removed server that
        has not learnt it was removed, §6)."""
        self._peers.pop(peer_id, None)
        link = self._links.pop(peer_id, None)
        if link is not None:
            self._keep(link.stop())

    # ------------------------------------------------------------ chaos

    def block(self, peer_ids: Iterable[int]) -> None:
        """Drop all traffic to and from `peer_ids` until healed."""
        for pid in peer_ids:
            self._blocked.add(pid)
            link = self._links.get(pid)
            if link is not None:
                link.discard_queue()  # what was "in flight" is lost in the partition

    def heal(self, peer_ids: Iterable[int] | None = None) -> None:
        """End the block of `peer_ids`, or of every peer."""
        if peer_ids is None:
            self._blocked.clear()
        else:
            self._blocked.difference_update(peer_ids)

    @property
    def blocked(self) -> frozenset[int]:
        return frozenset(self._blocked)

    # ------------------------------------------------------------ observation

    def connected(self, peer_id: int) -> bool:
        """Whether the outgoing connection to `peer_id` is established."""
        link = self._links.get(peer_id)
        return link is not None and link.conn is not None

    def stats(self) -> dict[str, Any]:
        peers = {}
        for pid, link in self._links.items():
            link.stats.queued = len(link.queue)
            peers[pid] = asdict(link.stats)
        return {**self.counters, **self._listener.counters, "unauthenticated": self._listener.unauthenticated,
                "peers": peers, "blocked": sorted(self._blocked)}

    # ------------------------------------------------------------ internals

    def _keep(self, task: asyncio.Task) -> None:
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    def _peer_down(self, peer_id: int) -> None:
        if self._on_peer_down is None or self._closed:
            return
        try:
            r = self._on_peer_down(peer_id)
            if inspect.isawaitable(r):
                self._keep(asyncio.ensure_future(r))
        except Exception:
            log.exception("on_peer_down(%d) failed", peer_id)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      adm: Admission) -> None:
        """Serve one accepted connection (the listener admitted it)."""
        conn = Connection(reader, writer, self.config)
        who = conn.peer
        try:
            set_nodelay(writer)
            try:
                async with asyncio.timeout(self.config.handshake_timeout):
                    hello = await server_handshake(
                        conn, cluster_id=self.cluster_id, token=self.token, node_id=self.node_id,
                        admin_allowed=self._on_admin is not None)
            except HandshakeError as e:
                if not adm.shed:  # a connection we closed to make room is not the peer's fault
                    self.counters["refused"] += 1
                    log.warning("refused connection from %s: %s", who, e.reason)
                conn.close()
                return
            except TimeoutError:
                self.counters["refused"] += 1
                log.debug("refused connection from %s: no handshake within %.1f s",
                          who, self.config.handshake_timeout)
                self._listener.admitted(adm)
                self._listener.timed_out(f"no handshake within {self.config.handshake_timeout:.1f} s")
                conn.abort()
                return
            self._listener.admitted(adm)
            conn.authenticated()
            if hello.role == ROLE_ADMIN:
                who = f"admin client at {conn.peer}"
                assert self._on_admin is not None
                await serve_admin(conn, self._on_admin)
            else:
                assert hello.node_id is not None
                who = f"node {hello.node_id} at {conn.peer}"
                await self._receive(conn, hello.node_id)
            conn.close()
        except (FrameError, ProtocolError) as e:
            self.counters["closed_bad"] += 1
            log.warning("closed connection from %s: %s", who, e)
            conn.abort()
        except OSError as e:
            log.info("connection from %s broken: %s", who, e or type(e).__name__)
            conn.abort()
        except MemoryError:
            # A frame we could not hold: drop this connection and strangers,
            # never the node (the memory is the network's, not the disk's).
            conn.abort()
            self._listener.exhausted(f"out of memory reading from {who}")
        except asyncio.CancelledError:
            # Only close() cancels a handler: end normally rather than re-raise.
            conn.abort()
        except Exception:
            self.counters["closed_bad"] += 1
            log.exception("closed connection from %s: unexpected error", who)
            conn.abort()

    async def _receive(self, conn: Connection, sender: int) -> None:
        old = self._incoming.get(sender)
        if old is not None:
            # The peer dials one connection at a time: an older one is left
            # over from before it restarted or reconnected.
            log.debug("node %d reconnected from %s; dropping its older connection", sender, conn.peer)
            old.abort()
        self._incoming[sender] = conn
        link = self._links.get(sender)
        if link is not None and link.conn is None:
            link.poke()  # it is back: dial it now rather than after the backoff
        on_message = self._on_message
        blocked = self._blocked
        counters = self.counters
        try:
            while True:
                frame = await conn.read_frame()
                if frame is None:
                    log.debug("node %d closed its connection to us", sender)
                    return
                if sender in blocked:
                    counters["blocked_in"] += 1
                    continue
                counters["received"] += 1
                r = on_message(sender, frame)
                if r is not None and inspect.isawaitable(r):
                    await r
        finally:
            if self._incoming.get(sender) is conn:
                del self._incoming[sender]
