"""A hand-driven network of RaftNodes for the paper-section tests.

Nothing moves unless the test says so: `tick` advances one node's clock,
`deliver` hands over the messages in flight (all of them, or those a
predicate picks), `deliver_all` repeats until the network is quiet.  Links
can be cut (`isolate`, `cut`) and healed; a message sent over a cut link is
lost.  After every step a node's Ready is carried out by the agent's own
driver (rafting/driver.py) -- persist (to a `MemoryStorage`), send, apply,
advance -- and the harness checks the promises that contract makes: a
granted vote is durable in the same Ready that carries it, committed entries
are durable before they are applied, and they are applied in order, each once.

Logs are written as lists of terms.  Index 1 always holds the founders'
configuration entry (term 0), as on a real disk after bootstrap, so a test's
`log=[1, 1, 2]` means entries 2, 3 and 4 of terms 1, 1 and 2.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterable
from collections.abc import Sequence
from dataclasses import dataclass

from rafting.driver import ReadyDriver
from rafting.raft import (
    ClusterConfig, Entry, EntryKind, HardState, Message, RaftNode, RaftSettings, Ready,
    RequestVote, RequestVoteResponse, Role, Snapshot,
)
from rafting.raft.codec import encode_config_bytes
from rafting.storage.memory import MemoryStorage

CONFIG = ClusterConfig(frozenset({1, 2, 3}))
SETTINGS = RaftSettings()


def config_entry(config: ClusterConfig = CONFIG) -> Entry:
    """What every founder writes at index 1 when it bootstraps."""
    return Entry(1, 0, EntryKind.CONFIG, encode_config_bytes(config))


def entries_of(terms: Iterable[int], config: ClusterConfig = CONFIG) -> list[Entry]:
    """The founders' configuration entry, then one entry per term, from index 2."""
    log = [config_entry(config)]
    for index, term in enumerate(terms, start=2):
        log.append(Entry(index, term, data=f"{index}@{term}".encode()))
    return log


def terms_of(node: RaftNode) -> list[int]:
    """The terms of a node's log from index 2 (the inverse of `entries_of`)."""
    return [node.log.term_at(i) for i in range(2, node.log.last_index + 1)]


@dataclass(frozen=True)
class Envelope:
    src: int
    dst: int
    msg: Message


class Network:
    def __init__(
        self,
        ids: Iterable[int] = (1, 2, 3),
        *,
        seed: int = 0,
        settings: RaftSettings = SETTINGS,
        config: ClusterConfig = CONFIG,
        logs: dict[int, list[int]] | None = None,
        terms: dict[int, int] | int = 0,
        votes: dict[int, int] | None = None,
    ) -> None:
        """Nodes `ids`, each fresh (bootstrapping `config`) unless `logs`,
        `terms` or `votes` say what its storage recovered."""
        self.seed = seed
        self.settings = settings
        self.config = config
        self.nodes: dict[int, RaftNode] = {}
        self.storage: dict[int, MemoryStorage] = {}
        self.drivers: dict[int, ReadyDriver] = {}
        self.applied: dict[int, list[Entry]] = {}
        self.readys: dict[int, list[Ready]] = {}
        self.in_flight: list[Envelope] = []
        self.sent: list[Envelope] = []  # everything ever sent, lost or not
        self.cut_links: set[tuple[int, int]] = set()
        logs = logs or {}
        votes = votes or {}
        for node_id in ids:
            term = terms.get(node_id, 0) if isinstance(terms, dict) else terms
            storage = MemoryStorage()
            storage.save_hard_state(HardState(term, votes.get(node_id)))
            if node_id in logs or term:
                storage.append(entries_of(logs.get(node_id, []), config))
                storage.sync()
            self.storage[node_id] = storage
            self.applied[node_id] = []
            self.readys[node_id] = []
            self._boot(node_id)
        self.flush()

    def _boot(self, node_id: int) -> None:
        storage = self.storage[node_id].reopen()
        node = self.nodes[node_id] = RaftNode(
            node_id, self.settings, random.Random(self.seed * 1000 + node_id),
            initial_config=self.config, hard_state=storage.hard_state, entries=list(storage.entries),
        )
        self.applied[node_id] = []  # a restarted state machine replays from scratch
        self.drivers[node_id] = ReadyDriver(node, storage, _Link(self, node_id), _Applier(self, node_id))

    def restart(self, node_id: int) -> None:
        """Crash `node_id` and start it again from its storage."""
        self.in_flight = [e for e in self.in_flight if e.dst != node_id]
        self._boot(node_id)
        self.flush()

    # --- the contract ---------------------------------------------------------

    def process(self, node_id: int) -> Ready:
        """Take `node_id`'s Ready and have the driver carry it out: persist,
        send (a leader's early messages too), apply, advance."""
        node, storage = self.nodes[node_id], self.storage[node_id]
        rd = node.ready()
        assert rd.snapshot is None, "snapshots (§7) are not modelled by this harness"
        if rd.hard_state is not None:
            assert rd.hard_state.term >= storage.hard_state.term, "the persisted term went back"
        self.drivers[node_id].handle(rd)
        self.readys[node_id].append(rd)
        return rd

    def flush(self) -> None:
        """Process every node's Ready until none has anything to say."""
        busy = True
        while busy:
            busy = False
            for node_id, node in self.nodes.items():
                if node.has_ready():
                    self.process(node_id)
                    busy = True

    # --- driving --------------------------------------------------------------

    def tick(self, node_id: int, n: int = 1) -> None:
        for _ in range(n):
            self.nodes[node_id].tick()
            self.flush()

    def tick_all(self, n: int = 1, deliver: bool = True) -> None:
        """`n` rounds of: every node ticks once, then the network settles."""
        for _ in range(n):
            for node in self.nodes.values():
                node.tick()
            self.flush()
            if deliver:
                self.deliver_all()

    def heartbeat(self, leader_id: int) -> None:
        """Tick the leader through one heartbeat period, then let the
        network settle."""
        self.tick(leader_id, self.settings.heartbeat_ticks)
        self.deliver_all()

    def step(self, dst: int, src: int, msg: Message) -> Ready:
        """Hand `dst` a message the test wrote itself; return the Ready it
        produces (already processed)."""
        self.nodes[dst].step(src, msg)
        return self.process(dst)

    def deliver(self, pick: Callable[[Envelope], bool] = lambda e: True) -> list[Envelope]:
        """Deliver the messages now in flight that `pick` selects (the others
        stay in flight); return those handed over."""
        chosen = [e for e in self.in_flight if pick(e)]
        self.in_flight = [e for e in self.in_flight if not pick(e)]
        delivered = []
        for envelope in chosen:
            if (envelope.src, envelope.dst) in self.cut_links:
                continue
            self.nodes[envelope.dst].step(envelope.src, envelope.msg)
            delivered.append(envelope)
            self.flush()
        return delivered

    def deliver_all(self, pick: Callable[[Envelope], bool] = lambda e: True, max_rounds: int = 1000) -> None:
        for _ in range(max_rounds):
            if not any(pick(e) for e in self.in_flight):
                return
            self.deliver(pick)
        raise AssertionError("the network did not settle")

    def drop(self, pick: Callable[[Envelope], bool] = lambda e: True) -> list[Envelope]:
        """Lose the messages in flight that `pick` selects."""
        dropped = [e for e in self.in_flight if pick(e)]
        self.in_flight = [e for e in self.in_flight if not pick(e)]
        return dropped

    def cut(self, a: int, b: int) -> None:
        self.cut_links |= {(a, b), (b, a)}

    def isolate(self, node_id: int) -> None:
        for other in self.nodes:
            if other != node_id:
                self.cut(node_id, other)

    def heal(self) -> None:
        self.cut_links.clear()

    # --- elections ------------------------------------------------------------

    def campaign(self, node_id: int) -> None:
        """Tick `node_id` alone until its election timeout fires and it asks
        for (pre-)votes."""
        asked = len(self.sent_of(RequestVote, src=node_id))
        for _ in range(self.settings.election_ticks_max):
            self.tick(node_id)
            if len(self.sent_of(RequestVote, src=node_id)) > asked:
                return
        raise AssertionError(f"node {node_id} never timed out")

    def elect(self, node_id: int, replicate: bool = True, attempts: int = 3) -> RaftNode:
        """Make `node_id` leader the way Raft does: its election timeout
        fires first and it wins the (pre-)vote, trying again after a lost
        round; then (if `replicate`) the network settles, so its no-op is
        committed wherever it can reach."""
        leader = self.nodes[node_id]
        for _ in range(attempts):
            self.campaign(node_id)
            self.deliver_all(pick=lambda e: isinstance(e.msg, (RequestVote, RequestVoteResponse)))
            if leader.role is Role.LEADER:
                break
        assert leader.role is Role.LEADER, f"node {node_id} is {leader.role}, not leader"
        if replicate:
            self.deliver_all()
        return leader

    # --- reading --------------------------------------------------------------

    def leaders(self) -> list[int]:
        return [i for i, n in self.nodes.items() if n.role is Role.LEADER]

    def sent_of(self, kind: type, src: int | None = None, dst: int | None = None) -> list[Envelope]:
        return [e for e in self.sent if isinstance(e.msg, kind)
                and (src is None or e.src == src) and (dst is None or e.dst == dst)]


class _Link:
    """A node's Transport: into the network's flight -- a granted vote must
    already be durable (Figure 2: before responding to RPCs)."""

    def __init__(self, net: Network, node_id: int) -> None:
        self.net, self.id = net, node_id

    def send(self, to: int, msg: Message) -> None:
        if isinstance(msg, RequestVoteResponse) and msg.vote_granted and not msg.pre_vote:
            hs = self.net.storage[self.id].hard_state
            assert (hs.term, hs.voted_for) == (msg.term, to), (
                f"node {self.id} grants {to} a vote in term {msg.term} but has persisted {hs}")
        envelope = Envelope(self.id, to, msg)
        self.net.sent.append(envelope)
        self.net.in_flight.append(envelope)


class _Applier:
    """A node's StateMachine: the list of what it applied -- durable entries
    only (on a learner, which does not sync: written ones), in order, each once."""

    def __init__(self, net: Network, node_id: int) -> None:
        self.net, self.id = net, node_id

    def apply(self, entries: Sequence[Entry]) -> None:
        applied, storage = self.net.applied[self.id], self.net.storage[self.id]
        for entry in entries:
            written = storage.term_at(entry.index) == entry.term and not self.net.nodes[self.id].is_voter
            assert storage.holds(entry) or written, f"node {self.id} applies {entry} before it is durable"
            expected = applied[-1].index + 1 if applied else 1
            assert entry.index == expected, f"node {self.id} applies {entry.index}, expected {expected}"
            applied.append(entry)

    def restore(self, snapshot: Snapshot) -> None:
        raise AssertionError("snapshots (§7) are not modelled by this harness")

    def snapshot(self) -> bytes:
        raise AssertionError("snapshots (§7) are not modelled by this harness")
