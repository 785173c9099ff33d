"""The TCP transport of one node: authenticated, framed, lossy by design.

Topology.  A node keeps one *outgoing* connection, opened by itself, to
each peer it may speak to first (Peers.wanted: a leader to every member, a
voter to the voters).  A learner speaks only to answer its leader, so it
opens none: `send` falls back to the connection the peer opened, and that
side's link reads the answer there (peer_link.py).  Two voters share two
TCP connections, a leader and a learner one.  The peer id of a connection
comes from its handshake, which both ends prove; Raft messages carry no
sender field.  Any node that proves the cluster token is heard, known peer
or not (a joining node, a removed one): what to make of its messages is
Raft's decision, not the transport's.

Sending is the business of one link per peer (rafting/net/peer_link.py):
it never blocks, drops the oldest message when its queue is full, and
reports a peer whose process is gone (`on_peer_down`) as soon as its
kernel closes the connection.  All the queues together stay within one
node-wide budget (rafting/net/budget.py): past it, the queues of the peers
named by `set_shed_first` (a node's Raft learners) lose their oldest
messages first, the fullest first.

Chaos.  `block`, `set_blocked` and `heal`: partition.py.
Radio.  A `LinkModel` (rafting/net/link_model.py), when given, judges each
message `send` queues: dropped (out of range, or lost), held back by its
delay and jitter (`call_later`: messages may overtake each other) and queued
when due unless its peer was removed or blocked meanwhile, or queued at once.
Only `send` is shaped: handshakes and the admin RPC are not.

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
from dataclasses import asdict
from typing import Any, Awaitable, Callable, Iterable, Mapping

from rafting.net.admin import AdminHandler, serve_admin
from rafting.net.budget import SendBudget
from rafting.net.settings import NetSettings
from rafting.net.connection import Address, Connection, as_address, format_address, set_nodelay
from rafting.net.errors import BindError, FrameError, HandshakeError, ProtocolError
from rafting.net.handshake import ROLE_ADMIN, server_handshake
from rafting.net.inbound import Deliver, FramePush
from rafting.net.link_model import LinkModel
from rafting.net.listener import Admission, Listener
from rafting.net.partition import Partition
from rafting.net.peer_link import Dialer, PeerLink

log = logging.getLogger(__name__)

MessageHandler = Callable[[int, bytes], Awaitable[None] | None]
PeerDownHandler = Callable[[int], Awaitable[None] | None]


class Transport(Partition):
    """The network endpoint of one node.  See the module docstring."""

    def __init__(self, node_id: int, listen: Address, peers: Mapping[int, Address],
                 cluster_id: str, token: str | bytes,
                 on_message: MessageHandler,
                 on_admin: AdminHandler | None = None,
                 on_peer_down: PeerDownHandler | None = None,
                 *, config: NetSettings = NetSettings(), links: LinkModel | None = None):
        token = token.encode() if isinstance(token, str) else token
        if not token:
            raise ValueError("the cluster token must not be empty")
        self.node_id = node_id
        self.listen = as_address(listen)
        self.cluster_id = cluster_id
        self.token = bytes(token)
        self.config = config
        self._on_message = on_message
        self._on_admin = on_admin
        self._on_peer_down = on_peer_down
        self.link_model = links  # radio-like links at the sender (link_model.py); None: none
        self._peers: dict[int, Address] = {}
        self._links: dict[int, PeerLink] = {}
        self.budget = SendBudget(config.queue_bytes_total, self._links)
        self._incoming: dict[int, Connection] = {}
        self._background: set[asyncio.Task] = set()
        self._blocked: set[int] = set()
        self._listener = Listener(config, self._accept, f"node {node_id}")
        self._started = False
        self._closed = False
        self.address: Address | None = None  # the bound address, once started
        self.counters = {"received": 0, "blocked_in": 0, "refused": 0, "closed_bad": 0, "unknown_peer": 0,
                         "answered": 0, "answers_dropped": 0, "blocked_out": 0}  # answers: sent on a peer's connection
        self._dialer = Dialer(node_id, cluster_id, self.token, config)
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
        self.address = as_address(bound)
        log.info("node %d listening on %s", self.node_id, format_address(self.address))
        for peer_id, addr in self._peers.items():
            self._links[peer_id] = self._link(peer_id, addr)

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
        """Queue `payload` (bytes, not to be mutated afterwards) for `peer_id`
        on its link, else on the connection it opened (`_answer`); never
        blocks.  False when dropped at once (unknown peer, blocked, not
        started).  FrameError for a payload over the maximum frame size."""
        link = self._links.get(peer_id)
        if link is None and peer_id not in self._incoming:
            self.counters["unknown_peer"] += 1
            return False
        if len(payload) > self.config.max_frame_size:
            raise FrameError(f"payload of {len(payload)} bytes exceeds the maximum frame size "
                             f"{self.config.max_frame_size}")
        if peer_id in self._blocked:
            self._count_blocked(link)
            return False
        model = self.link_model
        if model is not None and model.shaped:
            hold = model.judge(peer_id)
            if hold is None:
                return False  # lost on the radio, or out of its range: never sent
            if hold > 0:
                asyncio.get_running_loop().call_later(hold, self._release, peer_id, link, payload)
                return True
        return self._out(peer_id, link, payload)

    def _out(self, peer_id: int, link: PeerLink | None, payload: bytes) -> bool:
        return self._enqueue(link, payload) if link is not None else self._answer(peer_id, payload)

    def _enqueue(self, link: PeerLink, payload: bytes) -> bool:
        try:
            return link.enqueue(payload)
        except MemoryError:  # lost like any message the queue drops; Raft retries
            link.stats.dropped += 1
            log.error("out of memory queueing a message for node %d; dropped it", link.peer_id)
            return False

    def _answer(self, peer_id: int, payload: bytes) -> bool:
        """Write on the connection `peer_id` opened to us, at once: an answer
        (a learner's to its leader) is small, and one the socket cannot take
        now (past `batch_bytes` unsent: a stopped leader) is dropped like
        any lost message."""
        conn = self._incoming.get(peer_id)
        sent = conn is not None and conn.write_now(payload, self.config.batch_bytes)
        self.counters["answered" if sent else "answers_dropped"] += 1
        return sent

    def _count_blocked(self, link: PeerLink | None) -> None:
        if link is not None:
            link.stats.blocked += 1
        else:
            self.counters["blocked_out"] += 1

    def _release(self, peer_id: int, link: PeerLink | None, payload: bytes) -> None:
        """A message the link model held back is due: send it the way it was
        to go, unless its peer was removed, re-added or cut off meanwhile."""
        if self._closed or self._links.get(peer_id) is not link:
            return
        if peer_id in self._blocked:
            self._count_blocked(link)
            return
        self._out(peer_id, link, payload)

    def set_shed_first(self, peer_ids: Iterable[int]) -> None:
        """The peers whose queues lose messages first when the node-wide
        budget is exceeded (rafting/net/budget.py): a node's Raft learners,
        which count towards no quorum and are caught up later."""
        self.budget.shed_first = frozenset(peer_ids)

    # ------------------------------------------------------------ membership

    @property
    def peers(self) -> dict[int, Address]:
        return dict(self._peers)

    def set_peers(self, peers: Mapping[int, Address]) -> None:
        """Make the peer set exactly `peers` (this node's own id is ignored,
        so a whole configuration can be passed)."""
        wanted = {pid: as_address(a) for pid, a in peers.items() if pid != self.node_id}
        for pid in list(self._peers):
            if pid not in wanted:
                self.remove_peer(pid)
        for pid, addr in wanted.items():
            self.add_peer(pid, addr)

    def add_peer(self, peer_id: int, addr: Address) -> None:
        if peer_id == self.node_id or self._closed:
            return
        addr = as_address(addr)
        if self._peers.get(peer_id) == addr:
            return
        if peer_id in self._peers:
            self.remove_peer(peer_id)
        self._peers[peer_id] = addr
        if self._started:
            self._links[peer_id] = self._link(peer_id, addr)

    def remove_peer(self, peer_id: int) -> None:
        """Stop sending to `peer_id` and drop its queue.  Its messages are
        still received if it keeps connecting (e.g. a removed server that
        has not learnt it was removed, §6)."""
        self._peers.pop(peer_id, None)
        link = self._links.pop(peer_id, None)
        if link is not None:
            self._keep(link.stop())

    # ------------------------------------------------------------ observation

    def connected(self, peer_id: int) -> bool:
        """Whether the outgoing connection to `peer_id` is established."""
        link = self._links.get(peer_id)
        return link is not None and link.conn is not None

    def closed_by_peer(self, peer_id: int) -> bool:
        """Whether the peer's process is gone, as far as the outgoing connection
        to it tells: it last ended because its end closed it (EOF or reset, as
        a SIGKILL or a crash leaves it) and no new one is open -- the last dial
        was refused, if any -- not because it stalled (TCP_USER_TIMEOUT: a
        stopped or starved peer) or was cut here.  A refused dial to a peer
        never reached is no word: it may not have started yet."""
        link = self._links.get(peer_id)
        return link is not None and link.closed_by_peer and link.conn is None and link.stats.connects > 0

    def stats(self) -> dict[str, Any]:
        peers = {}
        for pid, link in self._links.items():
            link.stats.queued = len(link.queue)
            peers[pid] = asdict(link.stats)
        out = {**self.counters, **self._listener.counters, "unauthenticated": self._listener.unauthenticated,
               "peers": peers, "blocked": sorted(self._blocked), "queued_bytes": self.budget.queued}
        if self.link_model is not None:
            out["links"] = self.link_model.status()
        return out

    def connection_counts(self) -> dict[str, int]:
        """Since start: connections dialled (attempts) and made, accepted and refused; links kept now."""
        return {"links": len(self._links), "dials": self._dialer.dials, "connects": self._dialer.connects,
                "accepted": self._listener.counters["accepted"], "refused": self.counters["refused"]}

    # ------------------------------------------------------------ internals

    def _keep(self, task: asyncio.Task) -> None:
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    def _link(self, peer_id: int, addr: Address) -> PeerLink:
        return PeerLink(self._dialer, peer_id, addr, self.budget, self._peer_down, self._deliverer(peer_id))

    def _deliverer(self, sender: int) -> Deliver:
        """What hands `sender`'s frames up, from its connection or our link to it."""
        on_message = self._on_message
        blocked = self._blocked
        counters = self.counters

        def deliver(frame: bytes) -> Awaitable[None] | None:
            if sender in blocked:
                counters["blocked_in"] += 1
                return None
            counters["received"] += 1
            return on_message(sender, frame)

        return deliver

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
        # This frame lives as long as the connection: it must not hold a link
        # stopped meanwhile (its cancelled task, traceback and last batch).
        del old, link
        deliver = self._deliverer(sender)

        # From here on the socket's read callback hands each frame over
        # (rafting/net/inbound.py): no task wake-up or loop turn per message.
        push = FramePush.take_over(conn, deliver)
        try:
            await push.done
            log.debug("node %d closed its connection to us", sender)
        finally:
            push.done.cancel()  # (if we were cancelled: nobody will read it)
            if self._incoming.get(sender) is conn:
                del self._incoming[sender]
