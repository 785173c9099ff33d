"""The hard state (Figure 2: currentTerm, votedFor) and the snapshot (§7)
are replaced whole and atomically, and any damage to them is an error."""

from __future__ import annotations

import logging
import os

import pytest

from rafting.raft.messages import ClusterConfig, HardState, Snapshot, SnapshotMeta
from rafting.storage import CorruptStateError, DiskStorage, StorageError

SNAPSHOT = Snapshot(
    SnapshotMeta(7, 3, ClusterConfig(voters=frozenset({1, 2, 3}), learners=frozenset({4, 5}))),
    b"swarm state \x00\xff",
)


def test_hard_state_round_trips_with_and_without_a_vote(tmp_path):
    for hs in (HardState(term=5, voted_for=3), HardState(term=6, voted_for=None), HardState(2**40, 0)):
        with DiskStorage.open(tmp_path) as store:
            store.save_hard_state(hs)
        with DiskStorage.open(tmp_path) as store:
            assert store.hard_state == hs


def test_snapshot_round_trips_with_its_configuration(tmp_path):
    with DiskStorage.open(tmp_path) as store:
        store.save_snapshot(SNAPSHOT)
    with DiskStorage.open(tmp_path) as store:
        assert store.snapshot == SNAPSHOT
        assert (store.first_index, store.last_index, store.last_term) == (8, 7, 3)


def test_hard_state_is_replaced_atomically(tmp_path, monkeypatch):
    store = DiskStorage.open(tmp_path)
    store.save_hard_state(HardState(term=1, voted_for=1))
    replaced = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: replaced.append((a, b)) or real_replace(a, b))
    store.save_hard_state(HardState(term=2, voted_for=2))
    ((temp, final),) = replaced
    assert str(temp).endswith(".tmp") and final == tmp_path / "hardstate.bin"

    def crash(a, b):  # the process dies after writing the temp file, before the rename
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(StorageError):
        store.save_hard_state(HardState(term=3, voted_for=3))
    store.close()
    monkeypatch.undo()
    assert (tmp_path / "hardstate.bin.tmp").exists()
    with DiskStorage.open(tmp_path) as store:
        assert store.hard_state == HardState(term=2, voted_for=2)
    assert not (tmp_path / "hardstate.bin.tmp").exists()


@pytest.mark.parametrize("name", ["hardstate.bin.tmp", "snapshot.bin.tmp"])
def test_a_leftover_temp_file_is_ignored_and_removed(tmp_path, caplog, name):
    with DiskStorage.open(tmp_path) as store:
        store.save_hard_state(HardState(term=4, voted_for=1))
        store.save_snapshot(SNAPSHOT)
    (tmp_path / name).write_bytes(b"half a write")
    with caplog.at_level(logging.WARNING), DiskStorage.open(tmp_path) as store:
        assert store.hard_state == HardState(term=4, voted_for=1) and store.snapshot == SNAPSHOT
    assert not (tmp_path / name).exists()
    assert any(name in r.getMessage() for r in caplog.records)


def _every_damage(content: bytes):
    for offset in range(len(content)):
        yield "flip", content[:offset] + bytes([content[offset] ^ 0x04]) + content[offset + 1 :]
    for cut in range(len(content)):
        yield "cut", content[:cut]
    yield "extra", content + b"\x00"


@pytest.mark.parametrize("name", ["hardstate.bin", "snapshot.bin"])
def test_any_damage_to_hard_state_or_snapshot_raises_naming_the_file(tmp_path, name):
    with DiskStorage.open(tmp_path) as store:
        store.save_hard_state(HardState(term=9, voted_for=2))
        store.save_snapshot(SNAPSHOT)
    path = tmp_path / name
    content = path.read_bytes()
    for how, damaged in _every_damage(content):
        path.write_bytes(damaged)
        with pytest.raises(CorruptStateError) as info:
            DiskStorage.open(tmp_path).close()
        assert info.value.path == path and str(path) in str(info.value), how
