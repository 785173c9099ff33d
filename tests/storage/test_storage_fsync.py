"""Durability policy: group commit (one fsync per sync), "never" means no
fsync at all, and a failed write or fsync stops the store for good.  A log
segment is flushed with fdatasync (its data, size and block map), the small
whole-file replacements and directories with fsync: `fsyncs` counts both."""

from __future__ import annotations

import errno
import os

import pytest

from rafting.raft import Ready
from rafting.raft.messages import Entry, HardState
from rafting.storage import DiskStorage, StorageError


def make(lo: int, hi: int) -> list[Entry]:
    return [Entry(i, 1, data=b"u") for i in range(lo, hi + 1)]


@pytest.fixture
def fsyncs(monkeypatch):
    calls: list[int] = []
    for name in ("fsync", "fdatasync"):
        real = getattr(os, name)
        monkeypatch.setattr(os, name, lambda fd, real=real: calls.append(fd) or real(fd))
    return calls


def test_a_segment_is_flushed_with_fdatasync_and_survives_reopening(tmp_path, monkeypatch):
    """The timestamps fsync would add are never read back; the data, the
    size and the block map -- what fdatasync flushes -- are all recovery needs."""
    calls: list[str] = []
    for name in ("fsync", "fdatasync"):
        real = getattr(os, name)
        monkeypatch.setattr(os, name, lambda fd, real=real, name=name: calls.append(name) or real(fd))
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 1))
        store.sync()  # a new segment: its data, then the directory's new name
        calls.clear()
        store.append(make(2, 5))
        store.sync()
        assert calls == ["fdatasync"]
    with DiskStorage.open(tmp_path) as store:
        assert store.entries == make(1, 5)


def test_many_appends_share_one_fsync(tmp_path, fsyncs):
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 1))
        store.sync()  # creates the segment: file and directory
        fsyncs.clear()
        for i in range(2, 12):
            store.append(make(i, i))
        assert fsyncs == []  # appends only write
        store.sync()
        assert len(fsyncs) == 1
        store.sync()  # nothing new: nothing to flush
        assert len(fsyncs) == 1


def test_a_truncation_is_durable_once_sync_returns(tmp_path):
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 10))
        store.sync()
        store.truncate_from(4)
        store.sync()
        size = (tmp_path / "log" / f"{1:020d}.seg").stat().st_size
    with DiskStorage.open(tmp_path) as store:
        assert store.last_index == 3
    assert size == (tmp_path / "log" / f"{1:020d}.seg").stat().st_size


def test_fsync_never_calls_no_fsync(tmp_path, monkeypatch):
    def refuse(fd):
        raise AssertionError("fsync called under fsync='never'")

    monkeypatch.setattr(os, "fsync", refuse)
    monkeypatch.setattr(os, "fdatasync", refuse)
    with DiskStorage.open(tmp_path / "node", fsync="never", segment_bytes=64) as store:
        store.save_hard_state(HardState(term=1, voted_for=1))
        store.append(make(1, 20))
        store.truncate_from(5)
        store.sync()
    with DiskStorage.open(tmp_path / "node", fsync="never") as store:
        assert store.entries == make(1, 4) and store.hard_state.term == 1


def _eio(*args):
    raise OSError(errno.EIO, "simulated I/O error")


@pytest.mark.parametrize("failing", ["fsync", "pwrite"])
def test_a_failed_write_or_fsync_raises_and_every_later_write_is_refused(tmp_path, monkeypatch, failing):
    store = DiskStorage.open(tmp_path)
    store.append(make(1, 3))
    store.sync()
    for name in ("fsync", "fdatasync") if failing == "fsync" else (failing,):
        monkeypatch.setattr(os, name, _eio)
    with pytest.raises(StorageError, match="simulated I/O error"):
        store.append(make(4, 5))
        store.sync()
    monkeypatch.undo()  # the disk is fine again, but the store does not trust it
    for write in (
        lambda: store.append(make(4, 4)),
        lambda: store.sync(),
        lambda: store.truncate_from(2),
        lambda: store.save_hard_state(HardState(term=2)),
    ):
        with pytest.raises(StorageError, match="refused"):
            write()
    store.close()  # releases the files without trying to sync
    with DiskStorage.open(tmp_path) as store:
        assert store.entries[:3] == make(1, 3)


def test_a_failed_fsync_of_the_hard_state_raises(tmp_path, monkeypatch):
    store = DiskStorage.open(tmp_path)
    monkeypatch.setattr(os, "fsync", _eio)
    with pytest.raises(StorageError):
        store.save_hard_state(HardState(term=1, voted_for=1))
    with pytest.raises(StorageError, match="refused"):
        store.append(make(1, 1))
    store.close()


def test_a_learners_ready_is_written_without_fsync_and_its_first_voter_ready_syncs_it_all(tmp_path, fsyncs):
    """Ready.sync is False while the node is a learner: its entries reach
    the page cache only (a learner neither votes nor counts towards commit).
    The first Ready it persists as a voter fsyncs everything before it too:
    segments that filled meanwhile were synced when they were closed, so no
    later segment reaches the disk ahead of an earlier one."""
    with DiskStorage.open(tmp_path, segment_bytes=256) as store:
        store.persist(Ready(entries=make(1, 1)))
        fsyncs.clear()
        for i in range(2, 40):
            store.persist(Ready(entries=make(i, i), sync=False))
        rolled = len(fsyncs)
        assert 0 < rolled < 10, "only closing a full segment fsyncs a learner's log"
        store.persist(Ready(entries=make(40, 40)))  # promoted: a voter's Ready
        assert len(fsyncs) == rolled + 2  # the open segment, and the directory's new names
    with DiskStorage.open(tmp_path) as store:
        assert store.last_index == 40 and not store.lost_synced
