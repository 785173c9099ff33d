"""Workloads that walk DiskStorage through its dangerous windows, driven as
the agent drives it: one `store.persist(ready)` per core Ready
(rafting/storage/persist.py), so the order of writes, syncs and hard-state
saves is exactly the one a node issues.

Every workload is small (a few dozen entries, `segment_bytes` = 200, so a
segment holds about six entries and rolls, and compaction removes whole
files).  Together they reach: appends and syncs across segment rolls,
learner batches written without a sync, term and vote changes, a
truncation after a conflict (cutting a segment and removing later ones),
compactions (one removing the last segment, as `--snapshot-entries 1`
does), a snapshot install that resets the log, a clean reopen, and the end
of an abstention: a store whose synced tail was damaged before the
recording (so it recovers abstaining), then a Ready that appends the
re-fetched entries and, in the same Ready, lowers lost_tail_term to 0.

`Driver` keeps the oracle's ledger as a timeline of events stamped with
the recorder's operation count, so the explorer can ask what the node had
promised at any crash point (`Driver.ledger_at`).  `random_workload` draws
a seeded workload of the same steps for the soak.
"""

from __future__ import annotations

import bisect
import os
import random
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from rafting.raft.messages import ClusterConfig, Entry, HardState, Snapshot, SnapshotMeta
from rafting.raft.node import Ready
from rafting.storage import DiskStorage
from rafting.storage.framing import Outcome, read_frame

from .oracle import Ledger
from .recorder import Recorder

SEGMENT_BYTES = 200
CONFIG = ClusterConfig(frozenset({1, 2, 3}))
Event = tuple[str, object]


class Driver:
    """One node's store under a workload, and what it has promised."""

    def __init__(self, root: Path, segment_bytes: int = SEGMENT_BYTES) -> None:
        self.directory = root / "node"
        self.segment_bytes = segment_bytes
        self.recorder: Recorder | None = None
        self._store: DiskStorage | None = None
        self.ledger = Ledger()  # what is promised now
        self._stamps: list[int] = []
        self._events: list[Event] = []
        self._unsynced: dict[int, int] = {}  # appended, not yet covered by a sync
        self._loss_high: int | None = None  # S while the store abstains

    @property
    def store(self) -> DiskStorage:
        assert self._store is not None, "the workload must open the store first"
        return self._store

    @property
    def count(self) -> int:
        return self.recorder.count if self.recorder is not None else 0

    # --- the ledger ---------------------------------------------------------

    def _event(self, kind: str, value: object) -> None:
        _apply(self.ledger, (kind, value))
        self._stamps.append(self.count)
        self._events.append((kind, value))

    def ledger_at(self, point: int) -> Ledger:
        """What the node had promised once ops[:point] were done."""
        ledger = Ledger()
        for event in self._events[: bisect.bisect_right(self._stamps, point)]:
            _apply(ledger, event)
        return ledger

    # --- the steps ------------------------------------------------------------

    def open(self) -> None:
        self._store = DiskStorage.open(self.directory, fsync="always", segment_bytes=self.segment_bytes)
        self._note_abstention()
        self._verify()

    def close(self) -> None:
        self.store.close()
        self._store = None
        self._verify()

    def release(self) -> None:
        """Close the store if the workload left it open (the node was killed
        there); after the recording, so nothing of it is recorded."""
        if self._store is not None:
            self._store.close()
            self._store = None

    def reopen(self) -> None:
        self.close()
        self.open()

    def persist(self, ready: Ready) -> None:
        store = self.store
        before = store.hard_state
        # Doomed as soon as the node is handed the Ready (see oracle).
        doomed = [ready.truncate_from] if ready.truncate_from is not None else []
        doomed += [e.index for e in ready.entries if self.ledger.entries.get(e.index, e.term) != e.term][:1]
        snap = ready.snapshot
        if snap is not None and store.term_at(snap.meta.last_included_index) != snap.meta.last_included_term:
            doomed.append(snap.meta.last_included_index + 1)  # §7: the whole log goes
        if doomed:
            self._event("forget", min(doomed))
            self._unsynced = {i: t for i, t in self._unsynced.items() if i < min(doomed)}
        hs = ready.hard_state
        if hs is not None and before.lost_tail_term > 0 and hs.lost_tail_term == 0:
            waited = max(self._loss_high or 0, getattr(before, "lost_tail_index", 0))
            self._event("waited", waited)
            self._loss_high = None
        store.persist(ready)
        self._unsynced.update((e.index, e.term) for e in ready.entries)
        if (ready.entries or ready.truncate_from is not None) and ready.sync:
            self._event("ack", dict(self._unsynced))
            self._unsynced = {}
        if hs is not None:
            self._event("hard_state", hs)
        self._note_abstention()
        self._verify()

    def _note_abstention(self) -> None:
        if self.store.hard_state.lost_tail_term > 0 and self._loss_high is None:
            self._loss_high = max(self.ledger.entries, default=0)

    def _verify(self) -> None:
        if self.recorder is not None:
            self.recorder.verify()

    # --- helpers for workloads ----------------------------------------------

    @property
    def loss_high(self) -> int | None:
        """While the store abstains: the highest index it had acknowledged (S)."""
        return self._loss_high

    def segments(self) -> list[int]:
        """The first indexes of the log's segment files, oldest first."""
        return sorted(int(p.name.split(".")[0]) for p in (self.directory / "log").glob("*.seg"))


def _apply(ledger: Ledger, event: Event) -> None:
    kind, value = event
    if kind == "ack":
        assert isinstance(value, dict)
        ledger.entries.update(value)
    elif kind == "forget":
        assert isinstance(value, int)
        ledger.forget_from(value)
    elif kind == "hard_state":
        assert isinstance(value, HardState)
        ledger.hard_state = value
    elif kind == "waited":
        assert isinstance(value, int)
        ledger.waited = value


@dataclass(frozen=True)
class Workload:
    name: str
    run: Callable[[Driver], None]
    prepare: Callable[[Driver], None] | None = None  # before the recording: its files count as durable
    segment_bytes: int = SEGMENT_BYTES


def entries(lo: int, hi: int, term: int, size: int = 10) -> list[Entry]:
    return [Entry(i, term, data=b"x" * size) for i in range(lo, hi + 1)]


def snapshot(index: int, term: int) -> Snapshot:
    return Snapshot(SnapshotMeta(index, term, CONFIG), data=b"state as of %d" % index)


def _append_in_batches(d: Driver, lo: int, hi: int, term: int, batch: int = 3) -> None:
    for start in range(lo, hi + 1, batch):
        d.persist(Ready(entries=entries(start, min(start + batch - 1, hi), term)))


# --- the named workloads ------------------------------------------------------


def appends_across_rolls(d: Driver) -> None:
    d.open()
    d.persist(Ready(hard_state=HardState(1, 1)))
    d.persist(Ready(entries=entries(1, 1, 1)))
    d.persist(Ready(entries=entries(2, 4, 1)))
    d.persist(Ready(entries=entries(5, 9, 1)))  # rolls inside one append
    d.persist(Ready(hard_state=HardState(2, 3)))  # a vote in a new term
    d.persist(Ready(entries=entries(10, 11, 2), sync=False))  # a learner's batch: written, not synced
    d.persist(Ready(entries=entries(12, 14, 2)))  # one sync covers both
    d.reopen()
    d.persist(Ready(entries=entries(15, 16, 2, size=40)))
    d.close()


def truncation_after_conflict(d: Driver) -> None:
    d.open()
    d.persist(Ready(hard_state=HardState(1, 1)))
    _append_in_batches(d, 1, 16, 1)  # three segments
    # §5.3: a leader of term 2 disagrees from entry 4: cut the first segment,
    # remove the two after it, append its entries.
    d.persist(Ready(hard_state=HardState(2, None), truncate_from=4, entries=entries(4, 6, 2, size=4)))
    _append_in_batches(d, 7, 14, 2)
    # A leader of term 3 disagrees exactly from the last segment's first entry.
    last_first = d.segments()[-1]
    d.persist(Ready(hard_state=HardState(3, None), truncate_from=last_first,
                    entries=entries(last_first, last_first + 1, 3)))
    d.close()


def compaction(d: Driver) -> None:
    d.open()
    d.persist(Ready(hard_state=HardState(1, 1)))
    _append_in_batches(d, 1, 14, 1)
    d.persist(Ready(snapshot=snapshot(9, 1)))  # removes the first segment, keeps a partly covered one
    _append_in_batches(d, 15, 16, 1)
    d.persist(Ready(snapshot=snapshot(16, 1)))  # the whole log: the last segment goes (--snapshot-entries 1)
    d.persist(Ready(entries=entries(17, 17, 1)))
    d.persist(Ready(snapshot=snapshot(17, 1)))  # again, with a segment of one entry
    d.persist(Ready(entries=entries(18, 19, 1)))
    d.close()


def snapshot_install(d: Driver) -> None:
    d.open()
    d.persist(Ready(hard_state=HardState(1, 1)))
    _append_in_batches(d, 1, 10, 1)
    # §7: a leader of term 3 sends a snapshot the log does not hold: discard it all.
    d.persist(Ready(hard_state=HardState(3, None), snapshot=snapshot(12, 3), restore=True))
    _append_in_batches(d, 13, 15, 3)
    # A snapshot whose last entry the log holds with another term: discard again.
    d.persist(Ready(hard_state=HardState(4, None), snapshot=snapshot(14, 4), restore=True))
    d.persist(Ready(entries=entries(15, 17, 4)))
    d.close()


def _damaged_store(d: Driver) -> None:
    """Nine entries synced and acknowledged in term 1, then the last two
    records cut off the disk (decay the node did not cause)."""
    d.open()
    d.persist(Ready(hard_state=HardState(1, 1)))
    _append_in_batches(d, 1, 9, 1)
    d.close()
    cut_last_records(d.directory / "log", 2)


def ended(hs: HardState) -> HardState:
    """`hs` with its abstention over (and whatever the store keeps about the
    loss, where it keeps more than lost_tail_term, cleared with it)."""
    extra = {name: 0 for name in ("lost_tail_index", "lost_tail_last_term") if hasattr(hs, name)}
    return replace(hs, lost_tail_term=0, **extra)


def _a_leader_of_term_2_appears(d: Driver) -> HardState:
    hs = replace(d.store.hard_state, term=2, voted_for=None)  # still abstaining
    d.persist(Ready(hard_state=hs))
    return hs


def ending_an_abstention(d: Driver) -> None:
    d.open()  # recovery finds the damaged tail and abstains
    hs = _a_leader_of_term_2_appears(d)
    # It re-sends the lost entries and one of its own: the abstention ends in
    # the same Ready (rafting/raft/lost_tail.py).
    d.persist(Ready(entries=entries(8, 9, 1) + entries(10, 10, 2), hard_state=ended(hs)))
    d.persist(Ready(entries=entries(11, 12, 2)))
    d.close()


def ending_an_abstention_with_other_entries(d: Driver) -> None:
    d.open()
    hs = _a_leader_of_term_2_appears(d)
    # The lost entries were never committed; the new leader's log has
    # shorter entries of its own term there.
    d.persist(Ready(entries=entries(8, 9, 2, size=1), hard_state=ended(hs)))
    d.persist(Ready(entries=entries(10, 10, 2)))
    d.close()


def cut_last_records(log_dir: Path, count: int) -> None:
    """Cut the last `count` records off the newest segment (fewer if it
    holds no more: the first stays, so the segment is not left empty)."""
    last = sorted(log_dir.glob("*.seg"))[-1]
    data = last.read_bytes()
    offsets, offset = [], 0
    while offset < len(data):
        outcome, _, end = read_frame(data, offset)
        assert outcome is Outcome.OK, f"{last}: {outcome}"
        offsets.append(offset)
        offset = end
    count = min(count, len(offsets) - 1)
    if count > 0:
        os.truncate(last, offsets[-count])


WORKLOADS: dict[str, Workload] = {
    w.name: w for w in (
        Workload("appends_across_rolls", appends_across_rolls),
        Workload("truncation_after_conflict", truncation_after_conflict),
        Workload("compaction", compaction),
        Workload("snapshot_install", snapshot_install),
        Workload("ending_an_abstention", ending_an_abstention, prepare=_damaged_store),
        Workload("ending_an_abstention_with_other_entries", ending_an_abstention_with_other_entries,
                 prepare=_damaged_store),
    )
}


# --- random workloads (the soak) ----------------------------------------------


def random_workload(seed: int, steps: int = 12) -> Workload:
    """A seeded workload of the steps above, valid as a core would issue them."""
    rng = random.Random(seed)
    damaged = rng.random() < 0.4

    def run(d: Driver) -> None:
        d.open()
        if d.store.hard_state.term == 0:
            d.persist(Ready(hard_state=HardState(1, rng.choice((None, 1)))))
        for _ in range(steps):
            _random_step(d, rng)
        if rng.random() < 0.5:
            d.close()

    return Workload(f"random_{seed}", run, prepare=_damaged_store if damaged else None,
                    segment_bytes=rng.choice((120, 200, 400)))


def _random_step(d: Driver, rng: random.Random) -> None:
    store = d.store
    hs = store.hard_state
    floor, last = store.first_index - 1, store.last_index

    def batch(lo: int, term: int) -> list[Entry]:
        return [Entry(i, term, data=rng.randbytes(rng.randint(0, 40))) for i in range(lo, lo + rng.randint(1, 4))]

    def new_term() -> HardState:
        return replace(hs, term=hs.term + 1, voted_for=rng.choice((None, 1, 2)))

    roll = rng.random()
    if hs.lost_tail_term and roll < 0.3:
        # End the abstention as a leader of a later term would let it: its
        # entries reach past what was lost, one at least of its own term.
        term_hs = hs if hs.term > hs.lost_tail_term else new_term()
        upto = max(last + 1, d.loss_high or 0)
        fresh = [Entry(i, term_hs.term, data=rng.randbytes(rng.randint(0, 40))) for i in range(last + 1, upto + 1)]
        d.persist(Ready(entries=fresh, hard_state=ended(term_hs)))
    elif roll < 0.45:
        d.persist(Ready(entries=batch(last + 1, max(hs.term, 1)), sync=rng.random() < 0.85))
    elif roll < 0.55:
        d.persist(Ready(hard_state=new_term()))
    elif roll < 0.68 and last > floor:
        at = rng.randint(floor + 1, last)
        up = new_term()
        d.persist(Ready(hard_state=up, truncate_from=at, entries=batch(at, up.term)))
    elif roll < 0.8 and last > floor:
        at = rng.choice((last, rng.randint(floor + 1, last)))
        term = store.term_at(at)
        assert term is not None
        d.persist(Ready(snapshot=snapshot(at, term)))
    elif roll < 0.88:
        up = new_term()
        d.persist(Ready(hard_state=up, snapshot=snapshot(rng.randint(floor + 1, last + 3), up.term), restore=True))
    elif roll < 0.94:
        d.reopen()
    else:
        d.persist(Ready(entries=batch(last + 1, max(hs.term, 1))))
