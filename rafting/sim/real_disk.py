"""The simulator's disk, backed by the real DiskStorage in a temporary
directory (issue 9 item 2): the very store the agent uses refuses what it
refuses, and recovers what it recovers.

It runs with fsync="never" (speed; the simulated crash decides what is lost,
not the kernel): a crash cuts the unsynced records off the newest segment
and may leave a few bytes of a torn record after them (an unfinished batch
nobody was told of, which recovery must repair without abstaining); amnesia
then cuts into the synced records, which recovery must notice by itself and
record in the hard state -- the simulator no longer marks it by hand.
"""

from __future__ import annotations

import random
from pathlib import Path

from rafting.raft import Entry, HardState, Snapshot
from rafting.storage import DiskStorage
from rafting.storage.log_view import LogView


class RealDisk(LogView):
    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.store = DiskStorage.open(directory, fsync="never")
        self._synced = len(self.store.entries)
        self._view: list[Entry] | None = None  # what survives, while the node is down
        self._lost_synced = False  # amnesia struck; recovery must notice

    # --- what the node recovers ----------------------------------------------

    def reopen(self) -> None:
        if self._view is None:
            return
        self.store = DiskStorage.open(self.directory, fsync="never")
        if self._lost_synced and not (self.store.lost_synced or self.store.hard_state.term == 0):
            raise AssertionError(f"{self.directory}: storage did not notice it lost synced records")
        if [(e.index, e.term) for e in self.store.entries] != [(e.index, e.term) for e in self._view]:
            raise AssertionError(f"{self.directory}: recovered entries differ from what survived the crash")
        self._view, self._lost_synced = None, False
        self._synced = len(self.store.entries)

    @property
    def hard_state(self) -> HardState:
        hs = self.store.hard_state
        if self._lost_synced and hs.term and not hs.lost_tail_term:
            return HardState(hs.term, hs.voted_for, hs.term)  # what recovery will record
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

    # --- what the node writes ------------------------------------------------

    def save_snapshot(self, snap: Snapshot) -> None:
        old_floor, old_synced = self.snapshot_index, self._synced
        self.store.save_snapshot(snap)
        dropped = self.snapshot_index - old_floor
        self._synced = max(0, min(len(self.store.entries), old_synced - dropped))

    def truncate_from(self, index: int) -> None:
        self.store.truncate_from(index)
        self._synced = min(self._synced, len(self.store.entries))

    def append(self, entries: list[Entry]) -> None:
        self.store.append(entries)

    # --- faults ----------------------------------------------------------------

    def crash(self, rng: random.Random) -> None:
        """Lose some unsynced records, maybe leaving a torn one behind."""
        entries = self.store.entries
        keep = rng.randint(self._synced, len(entries))
        if keep < len(entries):
            self.store.truncate_from(self.snapshot_index + keep + 1)
        self._view = list(self.store.entries)
        log = self.store._log
        segment = log._segments[-1] if log._segments else None
        self._last = (segment.path, segment.first_index, list(segment.offsets)) if segment else None
        self.store.close()
        if segment is not None and keep < len(entries) and rng.random() < 0.5:
            with open(segment.path, "ab") as f:  # the start of a record never finished
                f.write(rng.randbytes(rng.randint(1, 40)))
        self._synced = len(self._view)

    def lose_synced_tail(self, rng: random.Random) -> bool:
        """After `crash`: cut into the newest segment's synced records (all
        its records are synced by now), maybe mid-record."""
        if self._last is None:
            return False
        path, first, offsets = self._last
        floor = self.snapshot_index
        candidates = [n for n in range(len(offsets)) if first + n > floor][-8:]
        if not candidates:
            return False
        pick = rng.choice(candidates)
        data = path.read_bytes()
        path.write_bytes(data[: offsets[pick] + rng.randint(0, 11)])
        lost_from = first + pick
        self._view = [e for e in self._view if e.index < lost_from]
        self._synced = len(self._view)
        self._lost_synced = True
        self._last = None
        return True
