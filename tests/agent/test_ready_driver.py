"""The Ready driver (rafting/driver.py) carries out the core's contract in
its order (rafting/raft/node.py): early messages, persist, messages, apply,
advance -- or apply first, which the contract allows -- and, once a Ready
failed part-way, takes no other."""

from __future__ import annotations

import pytest

from rafting.driver import DriverFailed, ReadyDriver
from rafting.raft import AppendEntries, AppendEntriesResponse, Entry, HardState, Ready, Snapshot, SnapshotMeta
from tests.raft.harness import CONFIG


class Record:
    """Storage, Transport, StateMachine and core at once, writing down each call."""

    def __init__(self, snapshot_due: bool = False, fail_persist: bool = False) -> None:
        self.calls: list[str] = []
        self.applied_index = 7
        self._due = snapshot_due
        self._fail = fail_persist

    # Transport
    def send(self, to, message):
        self.calls.append(f"send {type(message).__name__} to {to}")

    # Storage
    def persist(self, ready):
        if self._fail:
            raise OSError("disk full")
        self.calls.append("persist")

    # StateMachine
    def apply(self, entries):
        self.calls.append(f"apply {[e.index for e in entries]}")

    def restore(self, snapshot):
        self.calls.append(f"restore {snapshot.meta.last_included_index}")

    def snapshot(self):
        return b"state"

    # RaftNode
    def advance(self, ready):
        self.calls.append("advance")

    def snapshot_due(self):
        return self._due

    def compact(self, index, data):
        self.calls.append(f"compact {index} {data!r}")


def _ready(**kw) -> Ready:
    return Ready(hard_state=HardState(2, 1), entries=[Entry(7, 2)], committed=[Entry(6, 2)],
                 early_messages=[(2, AppendEntries(2, 1, 6, 2, (Entry(7, 2),), 6))],
                 messages=[(3, AppendEntriesResponse(2, True, 7))], **kw)


def _driver(rec: Record, **kw) -> ReadyDriver:
    return ReadyDriver(rec, rec, rec, rec, **kw)  # type: ignore[arg-type]


def test_a_ready_is_carried_out_early_messages_persist_messages_apply_advance():
    rec = Record()
    _driver(rec).handle(_ready())
    assert rec.calls == ["send AppendEntries to 2", "persist", "send AppendEntriesResponse to 3",
                         "apply [6]", "advance"]


def test_apply_first_applies_before_the_ready_is_persisted():
    """Committed entries are durable before the Ready that commits them, so
    step 3 may come first (the simulator checks that claim this way)."""
    rec = Record()
    _driver(rec, apply_first=True).handle(_ready())
    assert rec.calls == ["apply [6]", "send AppendEntries to 2", "persist", "send AppendEntriesResponse to 3",
                         "advance"]


def test_a_leaders_snapshot_is_restored_before_the_entries_after_it_are_applied():
    rec = Record()
    snap = Snapshot(SnapshotMeta(5, 2, CONFIG), b"s")
    _driver(rec).handle(Ready(snapshot=snap, restore=True, committed=[Entry(6, 2)]))
    assert rec.calls == ["persist", "restore 5", "apply [6]", "advance"]


def test_compaction_follows_the_cores_policy_only_when_asked():
    rec = Record(snapshot_due=True)
    _driver(rec).handle(_ready())
    assert not any(c.startswith("compact") for c in rec.calls)
    rec = Record(snapshot_due=True)
    _driver(rec, compact=True).handle(_ready())
    assert rec.calls[-2:] == ["compact 7 b'state'", "advance"]


def test_after_a_ready_failed_part_way_the_driver_takes_no_other():
    """Memory and storage may differ now: nothing may build on it."""
    rec = Record(fail_persist=True)
    driver = _driver(rec)
    with pytest.raises(OSError):
        driver.handle(_ready())
    assert rec.calls == ["send AppendEntries to 2"] and driver.failed  # never advanced, never answered
    with pytest.raises(DriverFailed):
        driver.handle(Ready())
