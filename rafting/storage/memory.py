"""MemoryStorage: the Storage contract (rafting/interfaces.py) kept in
memory, for the tests and the deterministic simulator.

It refuses what DiskStorage refuses, with the same exceptions (one contract
test runs against both: tests/storage/test_storage_contract.py), and it
remembers how much of the log was synced, which DiskStorage leaves to the
kernel: the hard state and the snapshot are durable as soon as they are
saved, appended entries only once `sync()` returned.  `crash(keep)` is what
a crash leaves behind; the object itself is what a reopen finds.
"""

from __future__ import annotations

from collections.abc import Sequence

from rafting.raft.lost_tail import record_lost_tail
from rafting.raft.messages import Entry, HardState, Snapshot
from rafting.raft.node import Ready

from .errors import StorageError
from .log_view import LogView
from .persist import persist_ready


class MemoryStorage(LogView):
    """Hard state, snapshot and the entries after it, in memory.  `entries`
    is the store's own list, as DiskStorage's is: read it, never change it."""

    def __init__(self) -> None:
        self._hard_state = HardState()
        self._snapshot: Snapshot | None = None
        self._entries: list[Entry] = []
        self._synced = 0  # entries[:_synced] survive a crash
        self._closed = False

    # --- reading ----------------------------------------------------------

    @property
    def hard_state(self) -> HardState:
        return self._hard_state

    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    @property
    def entries(self) -> list[Entry]:
        return self._entries

    @property
    def synced(self) -> int:
        """How many of `entries` were synced: a crash keeps at least these."""
        return self._synced

    # --- writing ----------------------------------------------------------

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise StorageError(f"memory storage: cannot {what}: the store is closed")

    def save_hard_state(self, hs: HardState) -> None:
        self._check_open("save the hard state")
        self._hard_state = hs

    def append(self, entries: Sequence[Entry]) -> None:
        """Entries must start at `last_index + 1` and be contiguous (ValueError
        otherwise, before anything is written).  Durable after `sync()`."""
        self._check_open("append")
        expected = self.last_index + 1
        for offset, entry in enumerate(entries):
            if entry.index != expected + offset:
                raise ValueError(f"entry index {entry.index} does not follow the log (expected {expected + offset})")
        self._entries.extend(entries)

    def truncate_from(self, index: int) -> None:
        """Drop every entry with index >= `index` (ValueError if that reaches
        into the snapshot)."""
        self._check_open("truncate the log")
        if index <= self.snapshot_index:
            raise ValueError(f"cannot truncate from {index}: entries through {self.snapshot_index} are in the snapshot")
        keep = index - self.first_index
        del self._entries[keep:]
        self._synced = min(self._synced, len(self._entries))

    def save_snapshot(self, snapshot: Snapshot) -> None:
        """Replace the snapshot; §7: keep the entries after it if the log
        holds its last entry with its term, else discard the whole log."""
        index, term = snapshot.meta.last_included_index, snapshot.meta.last_included_term
        if index < self.snapshot_index:
            raise ValueError(f"snapshot through {index} is older than the one stored (through {self.snapshot_index})")
        self._check_open("save a snapshot")
        if index > self.snapshot_index:
            if self.term_at(index) == term:
                drop = index - self.snapshot_index
                del self._entries[:drop]
                self._synced = max(self._synced - drop, 0)
            else:
                self._entries, self._synced = [], 0
        self._snapshot = snapshot

    def sync(self) -> None:
        self._check_open("sync")
        self._synced = len(self._entries)

    def persist(self, ready: Ready) -> None:
        """Step 1 of the core's Ready contract (rafting/storage/persist.py)."""
        persist_ready(self, ready)

    def close(self) -> None:
        self._closed = True

    def reopen(self) -> MemoryStorage:
        """What a restart finds: this very store (after `crash`, what survived)."""
        self._closed = False
        return self

    # --- what a crash leaves ----------------------------------------------

    def crash(self, keep: int) -> None:
        """Keep the first `keep` of `entries`, lose the rest.  Losing entries
        that were never synced is the fate of any unfinished write; losing
        synced ones is damage, which DiskStorage's recovery notices and
        records in the hard state (the node then abstains from elections
        until it has caught up: rafting/raft/node.py `_abstaining`) -- and
        so does this."""
        if not 0 <= keep <= len(self._entries):
            raise ValueError(f"cannot keep {keep} of {len(self._entries)} entries")
        if keep < self._synced:
            last = self._entries[self._synced - 1]
            self._hard_state = record_lost_tail(self._hard_state, last.index, last.term)
        del self._entries[keep:]
        self._synced = len(self._entries)

    def __repr__(self) -> str:
        return f"MemoryStorage(entries {self.first_index}..{self.last_index}, synced {self._synced})"
