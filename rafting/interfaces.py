"""What the Ready driver (rafting/driver.py) is handed, as typed protocols
in the spirit of hashicorp/raft's LogStore/StableStore, Transport and FSM.

- `Storage`: a node's durable state -- hard state (term, vote), snapshot and
  the log after it.  `DiskStorage` (rafting/storage/disk.py) keeps it in a
  directory, `MemoryStorage` (rafting/storage/memory.py) in memory for the
  tests and the simulator; both pass tests/storage/test_storage_contract.py.
- `Transport`: hands a Raft message to a peer, best effort (Raft retries).
  The agent's encodes it for TCP (rafting/agent/peers.py); the simulator's
  puts it on its fake network.
- `StateMachine`: what committed entries are applied to -- the swarm in the
  agent (rafting/agent/machine.py), a running digest in the simulator.

Structural typing: nothing needs to inherit from these.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from rafting.raft import Entry, HardState, Message, Ready, Snapshot


class Storage(Protocol):
    """Read at start (to build the RaftNode), written by the driver through
    `persist`, Figure 2's "stable storage"."""

    @property
    def hard_state(self) -> HardState: ...

    @property
    def snapshot(self) -> Snapshot | None: ...

    @property
    def entries(self) -> Sequence[Entry]:
        """The entries after the snapshot, contiguous from `first_index`."""
        ...

    @property
    def first_index(self) -> int: ...

    @property
    def last_index(self) -> int: ...

    def term_at(self, index: int) -> int | None: ...

    def save_hard_state(self, hs: HardState) -> None:
        """Durable on return."""

    def append(self, entries: Sequence[Entry]) -> None:
        """From `last_index + 1`, contiguous (ValueError otherwise); durable after `sync`."""

    def truncate_from(self, index: int) -> None:
        """Drop entries >= `index` (ValueError inside the snapshot)."""

    def save_snapshot(self, snapshot: Snapshot) -> None:
        """Durable on return; drops the entries it covers (§7)."""

    def sync(self) -> None:
        """Make every append and truncation so far durable."""

    def persist(self, ready: Ready) -> None:
        """Step 1 of the Ready contract (rafting/storage/persist.py)."""

    def close(self) -> None: ...


class Transport(Protocol):
    def send(self, to: int, message: Message) -> None:
        """Hand `message` to node `to`; it may be lost, never blocks."""


class StateMachine(Protocol):
    def apply(self, entries: Sequence[Entry]) -> None:
        """Apply committed entries, in log order, each once (every kind:
        the machine skips what is not its own)."""

    def restore(self, snapshot: Snapshot) -> None:
        """Become the state the leader's snapshot holds (§7)."""

    def snapshot(self) -> bytes:
        """The state as of the last entry applied, for compaction (§7)."""
