"""Recovery after a crash: a torn final write is cut off with a warning;
damage anywhere else raises CorruptLogError naming the file and the offset,
and never yields wrong entries."""

from __future__ import annotations

import itertools
import logging
import shutil

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from rafting.raft.messages import ClusterConfig, Entry, EntryKind, Snapshot, SnapshotMeta
from rafting.storage import CorruptLogError, DiskStorage

HEADER, ENTRY_HEAD = 12, 17
SMALL = 120


def make(lo: int, hi: int, term: int = 1) -> list[Entry]:
    kinds = list(EntryKind)
    # Data of varied length, including none, so records differ in size.
    return [Entry(i, term, kinds[i % len(kinds)], bytes(range(i % 7 * 3))) for i in range(lo, hi + 1)]


def build(directory, entries, segment_bytes=1 << 20, fsync="always"):
    with DiskStorage.open(directory, fsync=fsync, segment_bytes=segment_bytes) as store:
        store.append(entries)
    return sorted((directory / "log").iterdir())


def build_segments(directory, groups):
    """One segment per group of entries."""
    for group in groups:
        with DiskStorage.open(directory, segment_bytes=1) as store:
            store.append(group[:1])  # the last segment is full: this starts a new one
        with DiskStorage.open(directory) as store:
            store.append(group[1:])
    return sorted((directory / "log").iterdir())


def boundaries(entries):
    ends, at = [0], 0
    for e in entries:
        at += HEADER + ENTRY_HEAD + len(e.data)
        ends.append(at)
    return ends


def torn_warnings(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.parametrize("earlier_segments", [0, 2], ids=["one segment", "final of three"])
def test_a_log_cut_at_every_byte_offset_recovers_the_whole_records_before_the_cut(
    tmp_path, caplog, earlier_segments
):
    earlier = make(1, 3 * earlier_segments)
    tail = make(len(earlier) + 1, len(earlier) + 5)
    source = tmp_path / "source"
    groups = [earlier[i : i + 3] for i in range(0, len(earlier), 3)] + [tail]
    paths = build_segments(source, groups)
    assert len(paths) == earlier_segments + 1
    final = paths[-1].read_bytes()
    ends = boundaries(tail)
    assert ends[-1] == len(final)
    for cut in range(len(final) + 1):
        directory = tmp_path / f"cut{cut}"
        shutil.copytree(source, directory)
        victim = directory / "log" / paths[-1].name
        victim.write_bytes(final[:cut])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="rafting.storage"):
            store = DiskStorage.open(directory)
        whole = max(k for k, end in enumerate(ends) if end <= cut)
        assert store.entries == earlier + tail[:whole], cut
        warnings = torn_warnings(caplog)
        if cut not in ends:
            assert any(str(victim) in w and f"offset {ends[whole]}" in w for w in warnings), warnings
        elif 0 < cut < len(final):
            # Whole records, but short of what was synced (issue 9 item 1):
            # the store says so, and will not let the node vote.
            assert len(warnings) == 1 and "before the" in warnings[0] and "synced" in warnings[0], warnings
            assert store.lost_synced
        elif cut > 0:
            assert warnings == []
        # The torn bytes are gone for good: new appends land after the cut.
        more = make(store.last_index + 1, store.last_index + 2)
        store.append(more)
        store.close()
        with DiskStorage.open(directory) as again:
            assert again.entries == earlier + tail[:whole] + more


_counter = itertools.count()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bit_flips_are_reported_at_or_before_the_damage_or_leave_a_true_prefix(tmp_path, data):
    original = make(1, 8)
    directory = tmp_path / str(next(_counter))
    # No fsyncs here: this is about what recovery reads, not what reaches the disk.
    paths = build(directory, original, segment_bytes=SMALL, fsync="never")
    assert len(paths) >= 2
    victim = data.draw(st.sampled_from(paths), label="segment")
    content = bytearray(victim.read_bytes())
    flips = data.draw(
        st.lists(st.tuples(st.integers(0, len(content) - 1), st.integers(0, 7)), min_size=1, max_size=4),
        label="flips",
    )
    for offset, bit in flips:
        content[offset] ^= 1 << bit
    before = victim.read_bytes()
    damaged = [i for i, (a, b) in enumerate(zip(before, content)) if a != b]
    if not damaged:
        return  # the flips cancelled out
    victim.write_bytes(bytes(content))
    try:
        store = DiskStorage.open(directory, fsync="never", segment_bytes=SMALL)
    except CorruptLogError as err:
        event("raised")
        assert err.path == victim
        assert str(victim) in str(err) and f"offset {err.offset}" in str(err)
        assert err.offset <= damaged[0]
    else:
        event("recovered a prefix")
        with store:
            assert store.entries == original[: len(store.entries)]
            # Only the final record of the final segment may be given up.
            assert len(store.entries) >= len(original) - 1
            assert victim == paths[-1] or store.entries == original


def test_corruption_in_the_middle_of_the_final_segment_raises(tmp_path):
    entries = make(1, 5)
    (path,) = build(tmp_path, entries)
    content = bytearray(path.read_bytes())
    ends = boundaries(entries)
    content[ends[2] + HEADER + 3] ^= 0x10  # the payload of the third record
    path.write_bytes(bytes(content))
    with pytest.raises(CorruptLogError, match=f"offset {ends[2]}") as info:
        DiskStorage.open(tmp_path)
    assert info.value.path == path


def test_a_damaged_final_payload_is_a_torn_write(tmp_path, caplog):
    entries = make(1, 5)
    (path,) = build(tmp_path, entries)
    content = bytearray(path.read_bytes())
    content[-1] ^= 0x01
    path.write_bytes(bytes(content))
    with caplog.at_level(logging.WARNING), DiskStorage.open(tmp_path) as store:
        assert store.entries == entries[:4]
    assert any("payload CRC mismatch" in w for w in torn_warnings(caplog))


def test_a_zero_filled_tail_is_a_torn_write(tmp_path, caplog):
    entries = make(1, 3)
    (path,) = build(tmp_path, entries)
    path.write_bytes(path.read_bytes() + bytes(100))
    with caplog.at_level(logging.WARNING), DiskStorage.open(tmp_path) as store:
        assert store.entries == entries
    assert any(f"offset {boundaries(entries)[-1]}" in w for w in torn_warnings(caplog))
    assert path.stat().st_size == boundaries(entries)[-1]


def test_a_missing_segment_is_a_gap_and_raises(tmp_path):
    paths = build(tmp_path, make(1, 12), segment_bytes=SMALL)
    assert len(paths) >= 3
    paths[1].unlink()
    with pytest.raises(CorruptLogError, match="expected") as info:
        DiskStorage.open(tmp_path)
    assert info.value.path == paths[2] and info.value.offset == 0


def test_a_segment_whose_name_disagrees_with_its_records_raises(tmp_path):
    paths = build(tmp_path, make(1, 12), segment_bytes=SMALL)
    paths[-1].rename(paths[-1].with_name(f"{int(paths[-1].stem) - 1:020d}.seg"))
    with pytest.raises(CorruptLogError):
        DiskStorage.open(tmp_path)


def test_a_log_that_starts_late_without_a_snapshot_raises(tmp_path):
    paths = build(tmp_path, make(1, 12), segment_bytes=SMALL)
    paths[0].unlink()
    with pytest.raises(CorruptLogError, match="no snapshot|snapshot ends at 0"):
        DiskStorage.open(tmp_path)


def test_an_empty_final_segment_is_removed(tmp_path):
    paths = build(tmp_path, make(1, 4))
    stray = paths[0].with_name(f"{5:020d}.seg")
    stray.touch()  # a crash between creating a segment and writing to it
    with DiskStorage.open(tmp_path) as store:
        assert store.entries == make(1, 4)
        store.append(make(5, 6))
    with DiskStorage.open(tmp_path) as store:
        assert store.entries == make(1, 6)


def _snapshot(index, term):
    return Snapshot(SnapshotMeta(index, term, ClusterConfig(frozenset({1}))), b"")


def test_segments_left_by_an_interrupted_compaction_are_removed(tmp_path):
    paths = build(tmp_path, make(1, 12), segment_bytes=SMALL)
    saved = {p: p.read_bytes() for p in paths}
    with DiskStorage.open(tmp_path, segment_bytes=SMALL) as store:
        store.save_snapshot(_snapshot(10, 1))
    for path, content in saved.items():  # as if the unlinks never happened
        path.write_bytes(content)
    with DiskStorage.open(tmp_path, segment_bytes=SMALL) as store:
        assert store.entries == make(11, 12)
    assert len(list((tmp_path / "log").iterdir())) < len(paths)


def test_a_log_left_by_an_interrupted_snapshot_install_is_discarded(tmp_path):
    paths = build(tmp_path, make(1, 12), segment_bytes=SMALL)
    saved = {p: p.read_bytes() for p in paths}
    with DiskStorage.open(tmp_path, segment_bytes=SMALL) as store:
        store.save_snapshot(_snapshot(10, 5))  # the leader's: another term at 10
    for path, content in saved.items():
        path.write_bytes(content)
    with DiskStorage.open(tmp_path, segment_bytes=SMALL) as store:
        assert store.entries == [] and store.last_index == 10 and store.last_term == 5
