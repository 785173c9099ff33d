"""Issue 9 item 7 (and the storage half of item 1): the last segment's synced
length tells an unsynced batch torn by a power cut -- repaired, nobody was
told of it -- from damage to records already synced, which this node may
have acknowledged: cut off and remembered (the node abstains from elections
until caught up) when it reaches the end of the log, refused when sound
records follow it."""

import os

import pytest

from rafting.raft import Entry, HardState
from rafting.storage import DiskStorage
from rafting.storage.errors import CorruptLogError


def _entries(first, count, size=40):
    return [Entry(i, 3, data=bytes([i % 251]) * size) for i in range(first, first + count)]


def _crash(store: DiskStorage) -> None:
    """Stop without syncing, as SIGKILL or a power cut would."""
    store._closed = True
    store._log.close()
    os.close(store._lock_fd)


def _segment(path):
    (seg,) = sorted((path / "raft" / "log").glob("*.seg"))
    return seg


def _store_with(tmp_path, synced=10, unsynced=0):
    store = DiskStorage.open(tmp_path / "raft")
    store.save_hard_state(HardState(3, 1))
    store.append(_entries(1, synced))
    store.sync()
    if unsynced:
        store.append(_entries(synced + 1, unsynced))
    _crash(store)
    return _segment(tmp_path)


def test_a_hole_in_an_unsynced_batch_after_a_power_cut_is_repaired_without_abstaining(tmp_path):
    seg = _store_with(tmp_path, synced=10, unsynced=5)
    data = bytearray(seg.read_bytes())
    record = len(data) // 15  # records are all the same size
    # The second unsynced record's page never reached the disk; later ones did.
    data[11 * record : 12 * record] = bytes(record)
    seg.write_bytes(bytes(data))
    store = DiskStorage.open(tmp_path / "raft")  # raised "header CRC mismatch, followed by further data"
    assert store.last_index == 11
    assert not store.lost_synced and store.hard_state.lost_tail_term == 0
    store.close()


@pytest.mark.parametrize("damage", ["cut", "cut_at_a_record_boundary", "flip", "zero512"])
def test_damage_to_the_last_synced_records_is_cut_off_and_remembered(tmp_path, damage):
    seg = _store_with(tmp_path, synced=30)
    data = bytearray(seg.read_bytes())
    if damage == "cut":
        data = data[:-17]
    elif damage == "cut_at_a_record_boundary":
        data = data[: -2 * (len(data) // 30)]  # two whole records: the file looks clean
    elif damage == "flip":
        data[-5] ^= 0x10
    else:
        data[-512:] = bytes(512)
    seg.write_bytes(bytes(data))
    store = DiskStorage.open(tmp_path / "raft")
    assert store.last_index < 30
    assert store.lost_synced
    # Before the fix: 0, it would vote.  It knows how far its synced log reached: entry 30, term 3.
    assert store.hard_state == HardState(3, 1, lost_tail_term=3, lost_tail_index=30, lost_tail_last_term=3)
    store.close()
    store = DiskStorage.open(tmp_path / "raft")  # nothing left to repair, but it remembers
    assert not store.lost_synced and store.hard_state.lost_tail_term == 3
    store.close()


def test_damage_to_synced_records_followed_by_sound_ones_refuses_to_start(tmp_path):
    seg = _store_with(tmp_path, synced=10, unsynced=2)
    data = bytearray(seg.read_bytes())
    record = len(data) // 12
    data[4 * record + 20] ^= 0x01  # a payload byte of entry 5, synced
    seg.write_bytes(bytes(data))
    with pytest.raises(CorruptLogError, match="in synced data, followed by a sound record"):
        DiskStorage.open(tmp_path / "raft")
    assert seg.read_bytes() == bytes(data)  # left as it was, for a human to look at


def test_a_truncation_is_not_mistaken_later_for_lost_synced_records(tmp_path):
    store = DiskStorage.open(tmp_path / "raft")
    store.save_hard_state(HardState(3, 1))
    store.append(_entries(1, 10))
    store.sync()
    store.truncate_from(6)
    store.sync()
    store.append(_entries(6, 3))  # never synced, then torn
    _crash(store)
    seg = _segment(tmp_path)
    seg.write_bytes(seg.read_bytes()[:-3])
    store = DiskStorage.open(tmp_path / "raft")
    assert store.last_index == 7 and not store.lost_synced
    store.close()
