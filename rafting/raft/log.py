"""The in-memory Raft log: a snapshot's last included entry, then entries.

Indexes start at 1; index 0 with term 0 stands before the first entry.  After
compaction (§7) the log begins at `snapshot_index + 1` and `term_at` still
answers for `snapshot_index` (the snapshot's last included term), which is
all the consistency check of AppendEntries needs.  The log also remembers
every configuration entry it holds, so the configuration in force at any
index is known without a scan: a configuration takes effect the moment it is
appended (thesis §4.1), and falls back to the previous one if truncated.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable

from rafting.raft.messages import ClusterConfig, Entry, EntryKind, SnapshotMeta


class RaftLog:
    def __init__(self, snapshot: SnapshotMeta, entries: list[Entry],
                 decode_config: Callable[[bytes], ClusterConfig]) -> None:
        self._decode_config = decode_config
        self.snapshot_index = snapshot.last_included_index
        self.snapshot_term = snapshot.last_included_term
        self.entries: list[Entry] = []
        self.data_bytes = 0  # entry data held, for the snapshot policy
        # (index, config) for the snapshot's config and each config entry held.
        self._configs: list[tuple[int, ClusterConfig]] = [(self.snapshot_index, snapshot.config)]
        for entry in entries:
            if entry.index <= self.snapshot_index:
                continue
            self.append(entry)

    # --- reading ------------------------------------------------------------

    @property
    def last_index(self) -> int:
        return self.entries[-1].index if self.entries else self.snapshot_index

    @property
    def last_term(self) -> int:
        return self.entries[-1].term if self.entries else self.snapshot_term

    def term_at(self, index: int) -> int | None:
        """The term of the entry at `index`, or None if not held (compacted
        away before the snapshot, or beyond the end)."""
        if index == self.snapshot_index:
            return self.snapshot_term
        offset = index - self.snapshot_index - 1
        if 0 <= offset < len(self.entries):
            return self.entries[offset].term
        return None

    def term_of(self, index: int) -> int:
        """`term_at` for an index the caller knows is held (the snapshot's
        last entry, or one after it); a miss is a bug in the core."""
        term = self.term_at(index)
        if term is None:
            raise AssertionError(f"index {index} is not held (log {self.snapshot_index}..{self.last_index})")
        return term

    def entry(self, index: int) -> Entry:
        return self.entries[index - self.snapshot_index - 1]

    def slice(self, start: int, stop: int) -> list[Entry]:
        """Entries with start <= index < stop (both within the held log)."""
        base = self.snapshot_index + 1
        return self.entries[max(start - base, 0) : max(stop - base, 0)]

    def first_index_of_term(self, index: int) -> int:
        """The first held index whose term equals the term at `index`
        (fast backtracking, §5.3)."""
        term = self.term_at(index)
        while index - 1 > self.snapshot_index and self.term_at(index - 1) == term:
            index -= 1
        return index

    def last_index_of_term(self, term: int) -> int | None:
        for entry in reversed(self.entries):
            if entry.term == term:
                return entry.index
            if entry.term < term:
                break
        return None

    def is_up_to_date(self, last_log_index: int, last_log_term: int) -> bool:
        """§5.4.1: a candidate's log is at least as up to date as ours if its
        last term is later, or the same with an index at least as large."""
        if last_log_term != self.last_term:
            return last_log_term > self.last_term
        return last_log_index >= self.last_index

    @property
    def config(self) -> ClusterConfig:
        return self._configs[-1][1]

    def config_at(self, index: int) -> ClusterConfig:
        pos = bisect.bisect_right(self._configs, index, key=lambda c: c[0]) - 1
        return self._configs[max(pos, 0)][1]

    @property
    def config_index(self) -> int:
        return self._configs[-1][0]

    # --- changing -----------------------------------------------------------

    def append(self, entry: Entry) -> None:
        assert entry.index == self.last_index + 1, (entry.index, self.last_index)
        self.entries.append(entry)
        self.data_bytes += len(entry.data)
        if entry.kind is EntryKind.CONFIG:
            self._configs.append((entry.index, self._decode_config(entry.data)))

    def truncate_from(self, index: int) -> None:
        """Drop every entry at `index` and after (§5.3: a conflicting entry
        and all that follow it)."""
        assert index > self.snapshot_index
        cut = self.entries[index - self.snapshot_index - 1 :]
        self.data_bytes -= sum(len(e.data) for e in cut)
        del self.entries[index - self.snapshot_index - 1 :]
        while len(self._configs) > 1 and self._configs[-1][0] >= index:
            self._configs.pop()

    def compact(self, meta: SnapshotMeta) -> None:
        """Replace the log up to `meta.last_included_index` by the snapshot.
        Entries after it are kept if the log holds the snapshot's last entry
        with the same term (§7); otherwise the whole log goes."""
        if self.term_at(meta.last_included_index) == meta.last_included_term:
            keep = self.slice(meta.last_included_index + 1, self.last_index + 1)
        else:
            keep = []
        self.snapshot_index = meta.last_included_index
        self.snapshot_term = meta.last_included_term
        self.entries = []
        self.data_bytes = 0
        self._configs = [(self.snapshot_index, meta.config)]
        for entry in keep:
            self.append(entry)
