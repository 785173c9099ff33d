"""Crash states are enumerated, not hoped for (STYLE.md 13; issue 16 item 4).

The explorer (rafting/sim/crash_states) records every file-system operation
DiskStorage issues under small workloads, rebuilds each on-disk state a crash
may leave under its model (states.py), recovers each with the real store and
checks the oracle (oracle.py): no acknowledged entry lost without the node
knowing, no abstention when nothing synced was lost, no hard state the log
contradicts, no refusal to recover.  Reverting the fixes of issue 16 items 1
and 3 -- today's bodies, copied below -- must be caught.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

import rafting.storage.disk as disk_module
from rafting.raft.node import Ready
from rafting.sim.crash_states import WORKLOADS, Model, explore, random_workload
from rafting.sim.crash_states.explorer import record
from rafting.sim.crash_states.oracle import CONTRADICTS, LOST, NEEDLESS, Ledger, Recovered, check
from rafting.sim.crash_states.recorder import Recorder
from rafting.sim.crash_states.states import crash_states
from rafting.raft.messages import HardState
from rafting.storage.atomic import fsync_dir
from rafting.storage.segment_log import SegmentLog, datasync


@pytest.fixture(autouse=True)
def quiet(caplog):
    # Recovery warns of every repair it makes, thousands of times here.
    caplog.set_level(logging.ERROR, logger="rafting.storage")


# --- the recorder and the model -------------------------------------------------


def test_the_recorder_sees_every_kind_of_operation_the_storage_issues(tmp_path):
    kinds: set[str] = set()
    for name in ("truncation_after_conflict", "compaction"):
        recorder, _ = record(WORKLOADS[name], tmp_path / name)  # verify()s after every step
        kinds |= {op.kind for op in recorder.ops}
    assert kinds >= {"create", "mkdir", "write", "truncate", "fsync", "fdatasync", "fsync_dir",
                     "rename", "unlink", "close"}


def test_the_process_crash_state_is_the_directory_the_workload_left(tmp_path):
    recorder, _ = record(WORKLOADS["appends_across_rolls"], tmp_path)
    last = [s for s in crash_states(recorder.initial, recorder.ops) if s.point == len(recorder.ops)]
    assert last[0].family.startswith("all kept")
    assert last[0].image == Recorder(tmp_path).initial.image()


def test_a_new_name_is_durable_only_once_its_directory_is_fsynced(tmp_path):
    with Recorder(tmp_path) as rec:
        fd = os.open(tmp_path / "f", os.O_WRONLY | os.O_CREAT, 0o644)
        os.pwrite(fd, b"data", 0)
        os.fsync(fd)  # the data, not the name
        synced_file = rec.count
        fsync_dir(tmp_path)
        os.close(fd)
    by_point: dict[int, set] = {}
    for state in crash_states(rec.initial, rec.ops):
        by_point.setdefault(state.point, set()).add(state.image[1])
    assert () in by_point[synced_file]  # the file may be missing altogether
    assert by_point[len(rec.ops)] == {(("f", b"data"),)}


def test_an_unsynced_write_may_be_lost_kept_or_torn_at_sector_boundaries(tmp_path):
    (tmp_path / "f").write_bytes(b"")
    data = bytes(range(1, 151))
    with Recorder(tmp_path) as rec:
        fd = os.open(tmp_path / "f", os.O_WRONLY)
        os.pwrite(fd, data, 0)
        os.close(fd)
    found = {dict(s.image[1])["f"] for s in crash_states(rec.initial, rec.ops, Model(sector=64))}
    hole_then_data = bytes(128) + data[128:]
    zeros = bytes(150)  # the new size reached the disk, none of the data
    assert found == {b"", data, data[:64], data[:128], hole_then_data, zeros}


def test_the_oracle_tells_a_loss_the_node_knows_of_from_one_it_does_not():
    ledger = Ledger(entries={1: 1, 2: 1, 3: 1}, hard_state=HardState(1, 1))
    kept = Recovered(hard_state=HardState(1, 1), terms=((1, 1), (2, 1), (3, 1)))
    known = Recovered(hard_state=HardState(1, 1, lost_tail_term=1), terms=((1, 1),))
    unknown = Recovered(hard_state=HardState(1, 1), terms=((1, 1),))
    needless = Recovered(hard_state=HardState(1, 1, lost_tail_term=1), terms=kept.terms)
    assert check(ledger, kept) == [] and check(ledger, known) == []
    assert [kind for kind, _ in check(ledger, unknown)] == [LOST]
    assert [kind for kind, _ in check(ledger, needless)] == [NEEDLESS]


# --- the real storage ---------------------------------------------------------------


def test_no_crash_state_of_the_real_storage_violates_the_oracle():
    report = explore(WORKLOADS.values())
    print(report.summary())
    assert report.states > 1000
    if report.violations:
        pytest.fail(report.summary())


@pytest.mark.soak
def test_no_crash_state_of_random_workloads_violates_the_oracle():
    workloads = [random_workload(seed) for seed in range(200)]
    report = explore(workloads, samples=20, seed=1)
    print(report.summary())
    if report.violations:
        pytest.fail(report.summary())


# --- reverting item 1: the marker written late (today's bodies, 61e29f0) -----------


def _late_compact(self, through):
    assert self._floor <= through <= self.last_index
    del self._entries[: through - self._floor]
    self._floor = through
    while self._segments and self._segments[0].last_index <= through:
        segment = self._segments.pop(0)
        if not self._segments:
            self._close_fd()
        segment.path.unlink()  # the last segment too, and no marker rewritten
        self._dir_dirty = True


def _late_truncate_from(self, index):
    if index <= self._floor:
        raise ValueError(f"cannot truncate from {index}: entries through {self._floor} are in the snapshot")
    if index > self.last_index:
        return
    removed = False
    while self._segments and self._segments[-1].first_index >= index:
        segment = self._segments.pop()
        self._close_fd()
        segment.path.unlink()
        removed = True
    if removed:
        self._dir_dirty = True
        if self._durable:
            fsync_dir(self.directory)
            self._dir_dirty = False
    if self._segments and self._segments[-1].last_index >= index:
        segment = self._segments[-1]
        keep = index - segment.first_index
        cut = segment.offsets[keep]
        if self._fd is None:
            self._fd = os.open(segment.path, os.O_WRONLY)
        os.ftruncate(self._fd, cut)
        if self._durable:
            datasync(self._fd)
            self._dirty = False
        else:
            self._dirty = True
        del segment.offsets[keep:]
        segment.size = cut
    del self._entries[index - self._floor - 1 :]
    self._write_marker(durable=True)  # the smaller marker, after the cut


def _late_reset(self, floor):
    removed = bool(self._segments)
    while self._segments:
        segment = self._segments.pop()
        self._close_fd()
        segment.path.unlink()
    self._entries.clear()
    self._floor = floor
    if removed:
        self._dir_dirty = True
        if self._durable:
            fsync_dir(self.directory)
            self._dir_dirty = False
    self._write_marker(durable=True)  # after the unlinks


def test_reverting_item_1_the_marker_written_late_is_caught(monkeypatch):
    monkeypatch.setattr(SegmentLog, "compact", _late_compact)
    monkeypatch.setattr(SegmentLog, "truncate_from", _late_truncate_from)
    monkeypatch.setattr(SegmentLog, "reset", _late_reset)
    names = ("compaction", "truncation_after_conflict", "snapshot_install")
    report = explore([WORKLOADS[n] for n in names])
    print(report.summary())
    if not report.kinds()[NEEDLESS]:
        pytest.fail(report.summary())


# --- reverting item 3: the hard state saved before the log's sync -------------------


def _hard_state_first(store, ready: Ready) -> None:
    """persist_ready as of 61e29f0."""
    if ready.snapshot is not None:
        store.save_snapshot(ready.snapshot)
    if ready.truncate_from is not None:
        store.truncate_from(ready.truncate_from)
    if ready.entries:
        store.append(ready.entries)
    if ready.hard_state is not None:
        store.save_hard_state(ready.hard_state)
    if (ready.entries or ready.truncate_from is not None) and ready.sync:
        store.sync()


def _log_first_when_abstention_ends(store, ready: Ready) -> None:
    """Item 3's rule: a Ready that lowers lost_tail_term syncs the log
    before its hard state is saved."""
    if ready.snapshot is not None:
        store.save_snapshot(ready.snapshot)
    if ready.truncate_from is not None:
        store.truncate_from(ready.truncate_from)
    if ready.entries:
        store.append(ready.entries)
    syncs = bool(ready.entries or ready.truncate_from is not None) and ready.sync
    lowers = ready.hard_state is not None and ready.hard_state.lost_tail_term < store.hard_state.lost_tail_term
    if syncs and lowers:
        store.sync()
    if ready.hard_state is not None:
        store.save_hard_state(ready.hard_state)
    if syncs and not lowers:
        store.sync()


def test_reverting_item_3_the_hard_state_saved_first_is_caught(monkeypatch):
    monkeypatch.setattr(disk_module, "persist_ready", _hard_state_first)
    report = explore([WORKLOADS["ending_an_abstention"]])
    print(report.summary())
    if not (report.kinds()[LOST] and report.kinds()[CONTRADICTS]):
        pytest.fail(report.summary())


def test_syncing_the_log_before_a_hard_state_that_ends_an_abstention_passes(monkeypatch):
    monkeypatch.setattr(disk_module, "persist_ready", _log_first_when_abstention_ends)
    report = explore([WORKLOADS["ending_an_abstention"]])
    print(report.summary())
    if report.violations:
        pytest.fail(report.summary())
