"""The simulator's disk, backed by the real DiskStorage in a temporary
directory (issue 9 item 2): the very store the agent uses refuses what it
refuses, and recovers what it recovers.

It runs with fsync="always", on a RAM file system where the system has one
(/dev/shm: an fsync there costs a system call and no flush), so every rule of
a durable store is in force -- the synced marker included.  What a crash
loses is the simulator's to decide, and it is not kind (issue 16 item 5): a
crash writes nothing more -- no sync, no marker, no close -- and then it is
either
  - a SIGKILL: every write made so far stays (the page cache outlives the
    process), or
  - a power cut: the newest segment may lose its unsynced records, maybe
    leaving a torn record after what stays, and the marker may lose its last
    rewrite (the one since the last sync or durable write).
Recovery must repair either without believing it lost synced records
(`reopen` checks both ways).  Amnesia then cuts into the synced records,
which recovery must notice by itself and record in the hard state.  A
storage canary (rafting/sim/canaries.py) swaps the store's log for a buggy
one.
"""

from __future__ import annotations

import os
import random
from pathlib import Path

from rafting.raft import Entry, HardState, Snapshot
from rafting.raft.lost_tail import record_lost_tail
from rafting.sim.checks import Violation
from rafting.storage import DiskStorage
from rafting.storage.log_view import LogView

SEGMENT_BYTES = 256  # segments roll and compaction removes whole ones, as in a long run


class RealDisk(LogView):
    def __init__(self, directory: Path, log_class: type | None = None) -> None:
        self.directory = directory
        self._log_class = log_class  # a storage canary's log, or None
        self.store = self._open()
        self._synced = len(self.store.entries)
        self._view: list[Entry] | None = None  # what survives, while the node is down
        self._lost_synced = False  # amnesia struck; recovery must notice
        self._marker_kept = self._marker_bytes()  # what a power cut may leave of the marker

    def _open(self) -> DiskStorage:
        store = DiskStorage.open(self.directory, fsync="always", segment_bytes=SEGMENT_BYTES)
        if self._log_class is not None:
            store._log.__class__ = self._log_class
        return store

    def _marker_bytes(self) -> bytes:
        return self.store._log._marker.path.read_bytes()

    # --- what the node recovers ----------------------------------------------

    def reopen(self) -> None:
        if self._view is None:
            return
        was_abstaining = self.store.hard_state.lost_tail_term > 0
        self.store = self._open()
        if self._lost_synced and not (self.store.lost_synced or self.store.hard_state.term == 0):
            raise Violation(f"{self.directory}: storage did not notice it lost synced records")
        if not self._lost_synced and self.store.lost_synced:
            raise Violation(f"{self.directory}: after a clean crash storage believes it lost synced records "
                            f"(hard state {self.store.hard_state}): the node abstains for nothing")
        if not self._lost_synced and not was_abstaining and self.store.hard_state.lost_tail_term:
            raise Violation(f"{self.directory}: abstains after a clean crash: {self.store.hard_state}")
        if [(e.index, e.term) for e in self.store.entries] != [(e.index, e.term) for e in self._view]:
            raise Violation(f"{self.directory}: recovered entries differ from what survived the crash")
        self._view, self._lost_synced = None, False
        self._synced = len(self.store.entries)
        self._marker_kept = self._marker_bytes()

    @property
    def hard_state(self) -> HardState:
        hs = self.store.hard_state
        if self._lost_synced and not hs.lost_tail_term:
            return record_lost_tail(hs, 0, 0)  # what recovery will record (its reach aside)
        return hs

    def save_hard_state(self, hs: HardState) -> None:
        self.store.save_hard_state(hs)

    @property
    def snapshot(self) -> Snapshot | None:
        return self.store.snapshot

    @property
    def entries(self) -> list[Entry]:
        return self._view if self._view is not None else self.store.entries

    @property
    def synced(self) -> int:
        return self._synced

    def sync(self) -> None:
        self.store.sync()
        self._synced = len(self.store.entries)
        self._marker_kept = self._marker_bytes()

    # --- what the node writes ------------------------------------------------

    def save_snapshot(self, snap: Snapshot) -> None:
        meta = snap.meta
        compacts = self.store.term_at(meta.last_included_index) == meta.last_included_term
        old_floor, old_synced = self.snapshot_index, self._synced
        self.store.save_snapshot(snap)
        dropped = self.snapshot_index - old_floor
        self._synced = max(0, min(len(self.store.entries), old_synced - dropped))
        if not compacts:
            self._marker_kept = self._marker_bytes()  # a reset writes its marker durably
        # A compaction's rewrite is not durable: a power cut may undo it.

    def truncate_from(self, index: int) -> None:
        self.store.truncate_from(index)
        self._synced = min(self._synced, len(self.store.entries))
        self._marker_kept = self._marker_bytes()  # written durably

    def append(self, entries: list[Entry]) -> None:
        self.store.append(entries)

    # --- faults ----------------------------------------------------------------

    def crash(self, rng: random.Random) -> None:
        """SIGKILL or power cut (see the module's docstring)."""
        store, log = self.store, self.store._log
        segment = log._segments[-1] if log._segments else None
        entries = list(store.entries)
        floor = self.snapshot_index
        self._synced_through = floor + self._synced
        self._marker_now = self._marker_bytes()
        self._last = (segment.path, segment.first_index, list(segment.offsets)) if segment else None
        # Stop the store dead: release its files, write nothing.
        store._closed = True
        log.close()
        os.close(store._lock_fd)
        kept = floor + len(entries)
        if rng.random() < 0.5:  # a power cut
            if segment is not None:
                kept = self._lose_unsynced(rng, segment.path, segment.first_index, segment.offsets, kept)
            if rng.random() < 0.5:
                log._marker.path.write_bytes(self._marker_kept)
        self._view = [e for e in entries if e.index <= kept]
        self._synced = len(self._view)

    def _lose_unsynced(self, rng: random.Random, path: Path, first: int, offsets: list[int], last: int) -> int:
        """Cut the newest segment after a random record past the last sync
        (a segment is synced before the next one starts, so no other may
        lose anything); returns the last index kept."""
        keep = rng.randint(max(self._synced_through, first - 1), last)
        if keep < last:
            with open(path, "r+b") as f:
                f.truncate(offsets[keep + 1 - first])
                if rng.random() < 0.5:  # the start of a record never finished
                    f.seek(0, os.SEEK_END)
                    f.write(rng.randbytes(rng.randint(1, 40)))
        return keep

    def lose_synced_tail(self, rng: random.Random) -> bool:
        """After `crash`: decay of the newest segment's synced records, maybe
        mid-record.  (Decay and a stale marker together are the one loss the
        marker cannot tell, rafting/storage/synced.py: the marker is put
        back as the crash found it.)"""
        if self._last is None:
            return False
        path, first, offsets = self._last
        floor = self.snapshot_index
        synced = [n for n in range(len(offsets)) if floor < first + n <= self._synced_through]
        candidates = [n for n in synced if first + n <= floor + len(self._view)][-8:]
        if not candidates:
            return False
        self.store._log._marker.path.write_bytes(self._marker_now)
        pick = rng.choice(candidates)
        data = path.read_bytes()
        path.write_bytes(data[: offsets[pick] + rng.randint(0, 11)])
        lost_from = first + pick
        self._view = [e for e in self._view if e.index < lost_from]
        self._synced = len(self._view)
        self._lost_synced = True
        self._last = None
        return True
