"""The Storage contract (rafting/interfaces.py), one test suite for both
stores: what DiskStorage keeps in a directory, MemoryStorage keeps in memory,
refusing the same things with the same exceptions.  `reopen` is a restart:
DiskStorage recovers its directory; MemoryStorage is the same object."""

from __future__ import annotations

import pytest

from rafting.raft import ClusterConfig, Entry, EntryKind, HardState, Ready, Snapshot, SnapshotMeta
from rafting.storage import DiskStorage, StorageError
from rafting.storage.memory import MemoryStorage

CONFIG = ClusterConfig(frozenset({1, 2, 3}))


def entries(lo: int, hi: int, term: int = 1) -> list[Entry]:
    return [Entry(i, term, EntryKind.NORMAL, f"{i}@{term}".encode()) for i in range(lo, hi + 1)]


def snapshot(index: int, term: int) -> Snapshot:
    return Snapshot(SnapshotMeta(index, term, CONFIG), f"state@{index}".encode())


class Disk:
    def __init__(self, directory):
        self.directory = directory

    def open(self):
        return DiskStorage.open(self.directory, fsync="never")

    def reopen(self, store):
        store.close()
        return self.open()


class Memory:
    def open(self):
        return MemoryStorage()

    def reopen(self, store):
        store.close()
        return store.reopen()


@pytest.fixture(params=["disk", "memory"])
def kind(request, tmp_path):
    return Disk(tmp_path / "raft") if request.param == "disk" else Memory()


@pytest.fixture
def store(kind):
    s = kind.open()
    yield s
    s.close()


def shape(store):
    """Everything a node reads from its storage at start."""
    return (store.hard_state, store.snapshot, [(e.index, e.term, e.data) for e in store.entries],
            store.first_index, store.last_index)


def test_a_fresh_store_is_empty(store):
    assert shape(store) == (HardState(), None, [], 1, 0)
    assert store.term_at(0) == 0 and store.term_at(1) is None


def test_hard_state_is_kept_across_a_reopen(kind, store):
    store.save_hard_state(HardState(3, 2))
    store.save_hard_state(HardState(4, None, lost_tail_term=3))
    assert store.hard_state == HardState(4, None, lost_tail_term=3)
    store = kind.reopen(store)
    assert store.hard_state == HardState(4, None, lost_tail_term=3)
    store.close()


def test_appended_and_synced_entries_are_kept_across_a_reopen(kind, store):
    store.append(entries(1, 3))
    store.append(entries(4, 5, term=2))
    store.sync()
    assert [(e.index, e.term) for e in store.entries] == [(1, 1), (2, 1), (3, 1), (4, 2), (5, 2)]
    assert store.term_at(5) == 2 and store.term_at(6) is None
    before = shape(store)
    store = kind.reopen(store)
    assert shape(store) == before
    store.close()


@pytest.mark.parametrize("first", [0, 2, 4])
def test_an_append_that_does_not_follow_the_log_is_refused_and_writes_nothing(store, first):
    store.append(entries(1, 2))
    with pytest.raises(ValueError, match="does not follow the log"):
        store.append(entries(first, first + 1) if first else [Entry(3, 1), Entry(5, 1)])
    assert store.last_index == 2


def test_truncation_drops_the_suffix_and_the_log_continues_after_it(kind, store):
    store.append(entries(1, 5))
    store.sync()
    store.truncate_from(4)
    assert store.last_index == 3
    store.truncate_from(9)  # beyond the end: nothing to drop
    assert store.last_index == 3
    store.append(entries(4, 4, term=2))
    store.sync()
    store = kind.reopen(store)
    assert [(e.index, e.term) for e in store.entries] == [(1, 1), (2, 1), (3, 1), (4, 2)]
    store.close()


def test_a_snapshot_holding_the_logs_entry_keeps_the_entries_after_it(kind, store):
    """§7: "If existing log entry has same index and term as snapshot's last
    included entry, retain log entries following it"."""
    store.append(entries(1, 6))
    store.sync()
    store.save_snapshot(snapshot(4, 1))
    assert store.snapshot == snapshot(4, 1)
    assert (store.first_index, store.last_index) == (5, 6)
    assert store.term_at(4) == 1 and store.term_at(3) is None
    store = kind.reopen(store)
    assert store.snapshot == snapshot(4, 1)
    assert [e.index for e in store.entries] == [5, 6]
    store.close()


def test_a_snapshot_the_log_does_not_hold_replaces_the_whole_log(kind, store):
    """§7: otherwise "discard the entire log" (an InstallSnapshot from the leader)."""
    store.append(entries(1, 3))
    store.sync()
    store.save_snapshot(snapshot(5, 2))
    assert (store.entries, store.first_index, store.last_index) == ([], 6, 5)
    store.save_snapshot(snapshot(7, 2))  # beyond the log's end too
    assert (store.first_index, store.last_index, store.term_at(7)) == (8, 7, 2)
    store.append(entries(8, 8, term=2))
    store.sync()
    store = kind.reopen(store)
    assert store.snapshot == snapshot(7, 2) and [e.index for e in store.entries] == [8]
    store.close()


def test_a_snapshot_with_the_wrong_term_at_its_index_replaces_the_log(store):
    store.append(entries(1, 4))
    store.save_snapshot(snapshot(3, 2))
    assert store.entries == [] and store.last_index == 3


def test_compaction_is_refused_below_the_stored_snapshot_and_truncation_inside_it(store):
    store.append(entries(1, 6))
    store.save_snapshot(snapshot(4, 1))
    with pytest.raises(ValueError, match="older than the one stored"):
        store.save_snapshot(snapshot(3, 1))
    with pytest.raises(ValueError, match="in the snapshot"):
        store.truncate_from(4)
    with pytest.raises(ValueError, match="does not follow the log"):
        store.append(entries(4, 4))
    store.save_snapshot(snapshot(4, 1))  # the same one again: harmless
    assert [e.index for e in store.entries] == [5, 6]
    store.truncate_from(5)
    assert store.last_index == 4 and store.entries == []


def test_persist_carries_out_a_ready_in_the_contracts_order(kind, store):
    store.append(entries(1, 4))
    store.sync()
    # One Ready: a snapshot through 2, a conflicting suffix cut at 4 and
    # replaced, and a new term and vote.
    rd = Ready(hard_state=HardState(2, 3), snapshot=snapshot(2, 1), truncate_from=4,
               entries=entries(4, 5, term=2))
    store.persist(rd)
    assert store.hard_state == HardState(2, 3)
    assert [(e.index, e.term) for e in store.entries] == [(3, 1), (4, 2), (5, 2)]
    store = kind.reopen(store)
    assert [(e.index, e.term) for e in store.entries] == [(3, 1), (4, 2), (5, 2)]
    assert store.snapshot == snapshot(2, 1) and store.hard_state == HardState(2, 3)
    store.close()


def test_a_closed_store_refuses_writes(store):
    store.close()
    with pytest.raises(StorageError, match="closed"):
        store.append(entries(1, 1))
    with pytest.raises(StorageError, match="closed"):
        store.save_hard_state(HardState(1, None))


def test_memory_storage_keeps_what_was_synced_across_a_crash():
    """MemoryStorage alone knows what a crash keeps: synced entries, and of
    the rest as many as the crash spares; losing synced ones marks the hard
    state as DiskStorage's recovery does (tests/faults/test_lost_tail.py)."""
    store = MemoryStorage()
    store.save_hard_state(HardState(3, 1))
    store.append(entries(1, 4))
    store.sync()
    store.append(entries(5, 6))
    assert store.synced == 4 and not store.holds(Entry(5, 1)) and store.holds(Entry(4, 1))
    store.crash(5)  # one unsynced entry survived: no damage
    assert store.last_index == 5 and store.synced == 5 and store.hard_state == HardState(3, 1)
    store.crash(2)  # synced entries lost
    assert store.last_index == 2 and store.hard_state == HardState(3, 1, lost_tail_term=3, lost_tail_index=5, lost_tail_last_term=1)
