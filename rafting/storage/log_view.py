"""The read side of a store that keeps its log as a snapshot and a list of
the entries after it -- MemoryStorage, and the simulator's RealDisk -- with
`synced` telling how many of those entries a crash keeps.  DiskStorage reads
its own segment log instead."""

from __future__ import annotations

from rafting.raft.messages import Entry, Snapshot


def known_term(snapshot: Snapshot | None, index: int) -> int | None:
    """The term at `index` that needs no log entry: 0 for index 0, the
    snapshot's last term at its last index; None otherwise (ask the log)."""
    if index == 0:
        return 0
    if snapshot is not None and index == snapshot.meta.last_included_index:
        return snapshot.meta.last_included_term
    return None


class LogView:
    # What the class that mixes this in provides.
    @property
    def snapshot(self) -> Snapshot | None:
        raise NotImplementedError

    @property
    def entries(self) -> list[Entry]:
        raise NotImplementedError

    @property
    def synced(self) -> int:
        """How many of `entries` a crash keeps."""
        raise NotImplementedError

    @property
    def snapshot_index(self) -> int:
        snapshot = self.snapshot
        return snapshot.meta.last_included_index if snapshot else 0

    @property
    def first_index(self) -> int:
        """Index of the first entry in `entries` (the snapshot's last + 1)."""
        return self.snapshot_index + 1

    @property
    def last_index(self) -> int:
        """Index of the last entry in the log, or the snapshot's last."""
        return self.snapshot_index + len(self.entries)

    @property
    def last_term(self) -> int:
        return self.term_at(self.last_index) or 0

    def term_at(self, index: int) -> int | None:
        """Term of the entry at `index` if the log or the snapshot knows it
        (0 for index 0), else None."""
        known = known_term(self.snapshot, index)
        if known is not None:
            return known
        pos = index - self.first_index
        entries = self.entries
        return entries[pos].term if 0 <= pos < len(entries) else None

    def holds(self, entry: Entry) -> bool:
        """Is `entry` durable here: inside the snapshot, or synced with its term?"""
        if entry.index <= self.snapshot_index:
            return True
        pos = entry.index - self.first_index
        return pos < self.synced and self.entries[pos].term == entry.term
