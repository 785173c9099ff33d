"""Whom a node talks to, where they are, and the wire between them.

`Peers` answers "where is node n" -- the address the latest configuration
gives (a node that joined from another host), else the founders' (cluster
file or --peers), else host:base_port+n -- and "whom to keep a connection
to".  `WireTransport` is the driver's Transport (rafting/interfaces.py)
over the TCP one: it encodes each Raft message (rafting/raft/codec.py) and
queues it for its peer.
"""

from __future__ import annotations

from collections.abc import Callable

from rafting.addresses import Address, AddressBook
from rafting.cluster_file import parse_address
from rafting.net import Transport as NetTransport
from rafting.raft import AppendEntries, AppendEntriesResponse, ClusterConfig, Message, RaftNode, Role
from rafting.raft_wire import encode


class Peers:
    def __init__(self, node_id: int, book: AddressBook, raft: RaftNode) -> None:
        self.id = node_id
        self._book = book
        self._founders = dict(book.entries)
        self._raft = raft
        self._config_addresses: tuple[ClusterConfig | None, dict[int, Address]] = (None, {})

    def address_of(self, node_id: int) -> Address:
        """The address the latest configuration gives, else the founders',
        else host:base_port+id."""
        config = self._raft.config
        if config.addresses:
            if self._config_addresses[0] is not config:
                self._config_addresses = (config, {n: parse_address(a, f"node {n}'s address")
                                                   for n, a in config.addresses})
            if node_id in self._config_addresses[1]:
                return self._config_addresses[1][node_id]
        return self._book.address(node_id)

    @property
    def address(self) -> str:
        host, port = self.address_of(self.id)
        return f"{host}:{port}"

    def wanted(self) -> dict[int, Address]:
        """Whom to keep a connection to: whom this node may be the first to
        send to in its role.  The leader reaches every member; a voter the
        voters (a candidate asks them for votes; a follower answers the
        leader, and has its connection ready for the next one); a learner
        nobody: it only answers its leader, on the connection the leader
        opened (rafting/net/transport.py).  So a swarm of N agents and V
        voters opens about N + V*V connections: the followers' links to
        the learners, which they never used, were 40% of the start-up's
        handshakes, and the learners' own links to the voters (5 each at
        200 agents) most of the rest, and half of a leader's connections.
        A new leader dials its learners as it takes over (the node asks
        again on every change of role, leader or configuration:
        rafting/agent/node.py `_reach_peers`), before its first
        AppendEntries to them leave, paced (NetSettings dials_in_flight).
        (A learner that reached its leader alone, on the leader's first
        word, made every leader's first second a storm of its learners'
        handshakes: 6 elections at 300 agents.)"""
        raft = self._raft
        config = raft.config
        if raft.role is Role.LEADER or not config.voters:
            members = set(config.members) | set(self._founders)
        elif self.id in config.voters:
            members = set(config.voters)
            if raft.leader_id is not None:
                members.add(raft.leader_id)
        else:
            members = set()
        return {p: self.address_of(p) for p in members - {self.id}}


class WireTransport:
    """Encode each distinct message once per batch: a leader sends the same
    AppendEntries (or heartbeat) to every follower that is in step, and a
    hundred encodings of it were most of its work per frame.  Within one
    term a leader's log never changes under an index (§5.3, Leader
    Append-Only), so term, leader, prev index and term, entry count and
    commit name the message exactly."""

    __slots__ = ("_net", "_cache", "_on_first_ack")

    def __init__(self, net: NetTransport, on_first_ack: Callable[[], None]) -> None:
        self._net = net
        self._cache: dict[tuple[int, int, int, int, int, int], bytes] = {}
        self._on_first_ack: Callable[[], None] | None = on_first_ack

    def begin_batch(self) -> None:
        """Forget the encodings of the last batch (they would only pile up)."""
        self._cache.clear()

    def send(self, to: int, message: Message) -> None:
        self._net.send(to, self._encode(message))
        if self._on_first_ack is not None and type(message) is AppendEntriesResponse and message.success:
            # The first time this node accepted a leader's entries: worth an event.
            on_first_ack, self._on_first_ack = self._on_first_ack, None
            on_first_ack()

    def _encode(self, message: Message) -> bytes:
        if type(message) is not AppendEntries:
            return encode(message)
        key = (message.term, message.leader_id, message.prev_log_index, message.prev_log_term,
               len(message.entries), message.leader_commit)
        data = self._cache.get(key)
        if data is None:
            data = self._cache[key] = encode(message)
        return data
