"""Issue 16 items 1 and 3: a clean crash must never make a node believe it
lost synced data, and the end of an abstention is never saved before the
entries that justify it.

The synced marker (rafting/storage/synced.py) used to claim more than the
disk held in three windows: compaction unlinked the last segment and wrote
no marker; a truncation or a reset cut the log first and wrote the smaller
marker after.  A SIGKILL in any of them restarted the node abstaining, and
three such nodes wedged a cluster for good.  Each test here stops the store
in one window -- the process "dies" right after the cut, as SIGKILL would:
the page cache keeps every write made so far, nothing more is written -- and
recovers it."""

import os

import pytest

from rafting.raft import Entry, HardState, Snapshot, SnapshotMeta
from rafting.raft.node import Ready
from rafting.storage import DiskStorage
from rafting.storage.memory import MemoryStorage
from rafting.storage import segment_log

SMALL = 200  # bytes a segment: a few entries each, so segments roll


def _entries(first, count, term=3, size=40):
    return [Entry(i, term, data=bytes([i % 251]) * size) for i in range(first, first + count)]


def _kill(store: DiskStorage) -> None:
    """SIGKILL: nothing more is written (no sync, no marker), and what was
    written stays (the page cache outlives the process)."""
    store._closed = True
    store._log.close()
    os.close(store._lock_fd)


class Killed(BaseException):
    """The process died here."""


def _dies_after(monkeypatch, name):
    """Make os.<name> do its work, then kill the process."""
    real = getattr(os, name)

    def then_die(*args):
        real(*args)
        raise Killed(name)

    monkeypatch.setattr(segment_log.os, name, then_die)


def _store(tmp_path, count=12, **kw):
    store = DiskStorage.open(tmp_path / "raft", segment_bytes=SMALL, **kw)
    store.save_hard_state(HardState(3, 1))
    store.append(_entries(1, count))
    store.sync()
    return store


def _recovers_clean(tmp_path, **kw):
    store = DiskStorage.open(tmp_path / "raft", segment_bytes=SMALL, **kw)
    try:
        assert not store.lost_synced
        assert store.hard_state.lost_tail_term == 0, store.hard_state
        return store.last_index
    finally:
        store.close()


def _snapshot(index, term=3):
    return Snapshot(SnapshotMeta(index, term), b"state")


def test_a_compaction_that_removes_the_last_segment_is_no_loss_after_a_sigkill(tmp_path):
    store = _store(tmp_path)
    store.persist(Ready(snapshot=_snapshot(12)))  # --snapshot-entries 1: a Ready with only a snapshot
    assert not list((tmp_path / "raft" / "log").glob("*.seg"))
    _kill(store)
    assert _recovers_clean(tmp_path) == 12


def test_a_compaction_whose_marker_rewrite_a_power_cut_took_is_no_loss(tmp_path):
    store = _store(tmp_path)
    marker = tmp_path / "raft" / "log.synced"
    before = marker.read_bytes()
    store.save_snapshot(_snapshot(12))
    _kill(store)
    marker.write_bytes(before)  # the unlink reached the disk, the marker's page did not
    assert _recovers_clean(tmp_path) == 12


def test_a_sigkill_right_after_a_truncation_cut_the_segment_is_no_loss(tmp_path, monkeypatch):
    store = _store(tmp_path, count=4)  # one segment
    _dies_after(monkeypatch, "ftruncate")
    with pytest.raises(Killed):
        store.truncate_from(3)
    monkeypatch.undo()
    _kill(store)
    assert _recovers_clean(tmp_path) == 2


def test_a_sigkill_right_after_a_truncation_unlinked_a_segment_is_no_loss(tmp_path, monkeypatch):
    store = _store(tmp_path)
    assert len(list((tmp_path / "raft" / "log").glob("*.seg"))) > 2
    _dies_after(monkeypatch, "unlink")
    with pytest.raises(Killed):
        store.truncate_from(3)
    monkeypatch.undo()
    _kill(store)
    assert _recovers_clean(tmp_path) >= 2


def test_a_sigkill_right_after_a_reset_unlinked_a_segment_is_no_loss(tmp_path, monkeypatch):
    store = _store(tmp_path)
    _dies_after(monkeypatch, "unlink")
    with pytest.raises(Killed):
        store.save_snapshot(_snapshot(20, term=4))  # not in the log: the whole log goes
    monkeypatch.undo()
    _kill(store)
    _recovers_clean(tmp_path)


def test_with_fsync_never_nothing_is_marked_synced_and_no_loss_is_ever_claimed(tmp_path):
    store = _store(tmp_path, count=4, fsync="never")
    _kill(store)
    seg = sorted((tmp_path / "raft" / "log").glob("*.seg"))[-1]
    seg.write_bytes(seg.read_bytes()[:-30])  # what a power cut may do to a store that never syncs
    assert _recovers_clean(tmp_path, fsync="never") == 3


class _Recording(MemoryStorage):
    def __init__(self, hs):
        super().__init__()
        self._hard_state = hs
        self.calls = []

    def append(self, entries):
        self.calls.append("append")
        super().append(entries)

    def save_hard_state(self, hs):
        self.calls.append("save_hard_state")
        super().save_hard_state(hs)

    def sync(self):
        self.calls.append("sync")
        super().sync()


@pytest.mark.parametrize("voter", [True, False])
def test_a_ready_that_ends_an_abstention_syncs_the_log_before_saving_the_hard_state(voter):
    store = _Recording(HardState(5, None, 4, 9, 4))
    store.persist(Ready(hard_state=HardState(5, None), entries=_entries(1, 9, term=4), sync=voter))
    # Before the fix: append, save_hard_state, sync -- a power cut between the
    # last two left a node voting freely without the entries it had acknowledged.
    assert store.calls == ["append", "sync", "save_hard_state"]


def test_an_ordinary_ready_still_saves_the_hard_state_then_syncs_once():
    store = _Recording(HardState(5, None))
    store.persist(Ready(hard_state=HardState(6, 2), entries=_entries(1, 3)))
    assert store.calls == ["append", "save_hard_state", "sync"]


def test_recovery_that_cut_lost_synced_records_lowers_the_marker_durably_before_new_writes(tmp_path, monkeypatch):
    """Found by the crash-state explorer (tests/storage/test_crash_states.py):
    recovery cut the damaged synced tail but left the marker's smaller value
    to a plain pwrite; after new appends a power cut could keep the stale
    claim over unsynced bytes, and the node abstained again for nothing (or
    refused to start)."""
    from rafting.storage import synced

    store = _store(tmp_path, count=6)  # the last segment holds entries 4..6
    _kill(store)
    seg = sorted((tmp_path / "raft" / "log").glob("*.seg"))[-1]
    seg.write_bytes(seg.read_bytes()[:-20])  # decay of the last synced record
    writes = []
    real_write = synced.SyncedMarker.write

    def write(self, value, *, durable=False):
        writes.append((value, durable))
        return real_write(self, value, durable=durable)

    monkeypatch.setattr(synced.SyncedMarker, "write", write)
    store = DiskStorage.open(tmp_path / "raft", segment_bytes=SMALL)
    assert store.lost_synced
    claimed = [value for value, durable in writes if durable]
    assert claimed and claimed[0][1] <= seg.stat().st_size, writes
    store.close()
