"""The Ready driver: the one place that carries out the core's contract
(rafting/raft/node.py's docstring), used by the agent and by both test
harnesses (tests/raft/harness.py, rafting/sim/world.py).

For each Ready the core hands out, in this order:
  0. send the `early_messages` (a leader replicates while it writes,
     thesis §10.2.1);
  1. persist it (`Storage.persist`: snapshot, truncation, entries, hard
     state, one sync);
  2. send the `messages`, which promise what was just persisted (a granted
     vote, an acknowledged entry);
  3. restore the state machine from a leader's snapshot, apply `committed`
     and, if asked to, compact when the core's policy says so;
  4. `advance`.
Step 3 may also run first (`apply_first`): committed entries are durable
before the Ready that commits them (index <= the stable index), and the
simulator checks exactly that by applying before it writes.  The agent
applies last, so that its answers are on their way while its state machine
works.

A Ready that raised part-way leaves memory and storage apart: the driver
then refuses to handle another (`failed`), and its owner stops.  No Raft
decision is made here.
"""

from __future__ import annotations

from typing import Protocol

from rafting.interfaces import StateMachine, Storage, Transport
from rafting.raft import HardState, RaftNode, Ready
from rafting.raft.observations import Observation


class ReadyEvents(Protocol):
    """What a Ready may carry that is worth a line in a node's record."""

    def leading(self, term: int) -> None: ...

    def hard_state_saved(self, hs: HardState) -> None: ...

    def lost_tail(self, peer: int, believed: int, last: int) -> None: ...

    def observed(self, observations: list[Observation]) -> None: ...

    def restored(self, index: int) -> None: ...

    def compacted(self, index: int) -> None: ...


class DriverFailed(RuntimeError):
    """An earlier Ready was not carried out to the end."""


class ReadyDriver:
    def __init__(self, raft: RaftNode, storage: Storage, transport: Transport, machine: StateMachine, *,
                 apply_first: bool = False, compact: bool = False, events: ReadyEvents | None = None) -> None:
        self.raft = raft
        self.storage = storage
        self.transport = transport
        self.machine = machine
        self.apply_first = apply_first
        self.compact = compact  # snapshot when `raft.snapshot_due()` (else the owner decides when)
        self.events = events
        self.failed = False

    def process(self) -> int:
        """Handle Readys until the core has nothing more to say; return how many."""
        raft, count = self.raft, 0
        while raft.has_ready():
            self.handle(raft.ready())
            count += 1
        return count

    def handle(self, rd: Ready) -> None:
        """Carry out one Ready (already taken from the core)."""
        if self.failed:
            raise DriverFailed("an earlier Ready was not carried out: memory and storage may differ")
        try:
            if self.apply_first:
                self._apply(rd)
            send = self.transport.send
            if rd.early_messages and self.events is not None:
                # Only a leader sends these, each with its term: the node's
                # record says it led before anyone can have heard it lead.
                self.events.leading(rd.early_messages[0][1].term)
            for dst, message in rd.early_messages:
                send(dst, message)
            self.storage.persist(rd)
            for dst, message in rd.messages:
                send(dst, message)
            if self.events is not None:
                if rd.hard_state is not None:  # durable now: an abstention's end may be told
                    self.events.hard_state_saved(rd.hard_state)
                for peer, believed, last in rd.lost_tails:
                    self.events.lost_tail(peer, believed, last)
                if rd.observations:  # votes, rounds, rejections: told once what they promise is durable
                    self.events.observed(rd.observations)
            if not self.apply_first:
                self._apply(rd)
            self.raft.advance(rd)
        except BaseException:
            self.failed = True
            raise

    def _apply(self, rd: Ready) -> None:
        if rd.snapshot is not None and rd.restore:
            self.machine.restore(rd.snapshot)
            if self.events is not None:
                self.events.restored(rd.snapshot.meta.last_included_index)
        if rd.committed:
            self.machine.apply(rd.committed)
        # Asked at every Ready, not only at a commit: a leader's snapshot waits
        # for its followers to catch up (Snapshots.snapshot_due), which they
        # do between commits.
        if self.compact and self.raft.snapshot_due():
            index = self.raft.applied_index
            self.raft.compact(index, self.machine.snapshot())
            if self.events is not None:
                self.events.compacted(index)
