"""Crash states are enumerated, not hoped for (STYLE.md 13; issue 16 item 4).

The explorer (rafting/sim/crash_states) records every file-system operation
DiskStorage issues under small workloads, rebuilds each on-disk state a crash
may leave under its model (states.py), recovers each with the real store and
checks the oracle (oracle.py): no acknowledged entry lost without the node
knowing, no abstention when nothing synced was lost, no hard state the log
contradicts, no refusal to recover.  Reverting the fixes of issue 16 items 1
(the marker written late) and 3 (the hard state saved before the log's sync)
must be caught.
"""

from __future__ import annotations

import logging
import os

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
from rafting.storage.segment_log import SegmentLog
from tests.storage.conftest import EXPLORED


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


def test_no_crash_state_of_the_real_storage_violates_the_oracle(request):
    report = explore(WORKLOADS.values())
    request.config.stash[EXPLORED].append(report.summary())
    assert report.states > 1000
    if report.violations:
        pytest.fail(report.summary())


@pytest.mark.soak
def test_no_crash_state_of_random_workloads_violates_the_oracle(request):
    workloads = [random_workload(seed) for seed in range(200)]
    report = explore(workloads, samples=20, seed=1)
    request.config.stash[EXPLORED].append(report.summary())
    if report.violations:
        pytest.fail(report.summary())


# --- reverting item 1: the marker written late ----------------------------------


def _marker_late(method):
    """`method` with every marker write it makes held back until its unlinks
    and cuts are done: the order item 1 forbids, and the one 61e29f0 had
    (truncate_from and reset wrote the smaller marker after cutting, compact
    removed the last segment and never rewrote it).  It wraps the method of
    the day rather than a copy of 61e29f0's body: the copy stopped running
    once the marker gained S (_write_marker lost its `durable` argument),
    while this keeps its meaning whatever the internals become."""

    def reverted(self, *args):
        marker, held = self._marker, []
        write = marker.write
        marker.write = lambda *a, **k: held.append((a, k))
        try:
            return method(self, *args)
        finally:
            del marker.write
            for a, k in held:
                write(*a, **k)

    return reverted


def test_reverting_item_1_the_marker_written_late_is_caught(monkeypatch):
    for name in ("compact", "truncate_from", "reset"):
        monkeypatch.setattr(SegmentLog, name, _marker_late(getattr(SegmentLog, name)))
    names = ("compaction", "truncation_after_conflict", "snapshot_install")
    report = explore([WORKLOADS[n] for n in names])
    print(report.summary())
    caught = {v.workload for v in report.violations if v.kind == NEEDLESS}
    # A compaction's late marker is caught only where recovery does not
    # itself take a missing segment within the snapshot for compacted.
    if not caught >= {"truncation_after_conflict", "snapshot_install"}:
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


def test_reverting_item_3_the_hard_state_saved_first_is_caught(monkeypatch):
    monkeypatch.setattr(disk_module, "persist_ready", _hard_state_first)
    report = explore([WORKLOADS["ending_an_abstention"]])
    print(report.summary())
    if not (report.kinds()[LOST] and report.kinds()[CONTRADICTS]):
        pytest.fail(report.summary())


def test_syncing_the_log_before_a_hard_state_that_ends_an_abstention_passes():
    # The storage's own persist_ready (rafting/storage/persist.py) has item 3's order.
    report = explore([WORKLOADS["ending_an_abstention"]])
    print(report.summary())
    if report.violations:
        pytest.fail(report.summary())
