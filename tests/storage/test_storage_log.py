"""The log, the snapshot and the hard state survive close and reopen exactly;
segments roll over, truncate and compact as whole files (§5.3, §7)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rafting.raft.messages import ClusterConfig, Entry, EntryKind, HardState, Snapshot, SnapshotMeta
from rafting.storage import DiskStorage, StorageError

SMALL = 200  # bytes per segment: a few records each


def make(lo: int, hi: int, term: int = 1, size: int = 20) -> list[Entry]:
    kinds = list(EntryKind)
    return [Entry(i, term, kinds[i % len(kinds)], bytes([i % 256]) * size) for i in range(lo, hi + 1)]


def segments(store: DiskStorage) -> list[str]:
    return sorted(p.name for p in (store.directory / "log").iterdir())


def snap(index: int, term: int, data: bytes = b"state") -> Snapshot:
    config = ClusterConfig(voters=frozenset({1, 2, 3}), learners=frozenset({7}))
    return Snapshot(SnapshotMeta(index, term, config), data)


def reopen(store: DiskStorage, **kwargs) -> DiskStorage:
    store.close()
    return DiskStorage.open(store.directory, **kwargs)


def test_a_fresh_directory_is_an_empty_log(tmp_path):
    with DiskStorage.open(tmp_path / "node") as store:
        assert store.hard_state == HardState()
        assert store.snapshot is None
        assert store.entries == []
        assert (store.first_index, store.last_index, store.last_term) == (1, 0, 0)


def test_append_truncate_snapshot_and_hard_state_survive_reopen(tmp_path):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.save_hard_state(HardState(term=3, voted_for=2))
    store.append(make(1, 20, term=1))
    store.truncate_from(15)
    store.append(make(15, 30, term=3))
    store.sync()
    store.save_snapshot(snap(10, 1))
    store.append(make(31, 33, term=3))
    before = (store.hard_state, store.snapshot, list(store.entries))
    store = reopen(store, segment_bytes=SMALL)
    assert (store.hard_state, store.snapshot, store.entries) == before
    assert [e.index for e in store.entries] == list(range(11, 34))
    assert store.term_at(10) == 1 and store.term_at(14) == 1 and store.term_at(15) == 3
    store.close()


def test_entries_roll_over_into_several_segments_named_by_first_index(tmp_path):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    for lo in range(1, 60, 7):  # batches that straddle segment boundaries
        store.append(make(lo, lo + 6))
        store.sync()
    names = segments(store)
    assert len(names) > 5
    firsts = [int(name.removesuffix(".seg")) for name in names]
    assert firsts[0] == 1 and firsts == sorted(firsts)
    assert all(name == f"{first:020d}.seg" for name, first in zip(names, firsts))
    for path in (store.directory / "log").iterdir():
        # A segment is closed once it reaches the limit: at most one record over.
        assert path.stat().st_size < SMALL + 12 + 17 + 20
    before = list(store.entries)
    assert reopen(store, segment_bytes=SMALL).entries == before


def test_one_batch_may_span_several_segments(tmp_path):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.append(make(1, 50))
    store.sync()
    assert len(segments(store)) > 5
    assert reopen(store).entries == make(1, 50)


@pytest.mark.parametrize("cut", [1, 2, 5, 6, 7, 13, 29, 30])
def test_truncate_across_segment_boundaries(tmp_path, cut):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.append(make(1, 30, term=1))
    store.sync()
    store.truncate_from(cut)
    store.sync()
    assert store.last_index == cut - 1
    store.append(make(cut, 40, term=2))
    store.sync()
    expected = make(1, cut - 1, term=1) + make(cut, 40, term=2)
    assert store.entries == expected
    store = reopen(store, segment_bytes=SMALL)
    assert store.entries == expected
    # The segments still tile the log: every name is the index of its first record.
    firsts = [int(n.removesuffix(".seg")) for n in segments(store)]
    assert firsts[0] == 1
    store.close()


def test_truncate_beyond_the_end_is_a_no_op(tmp_path):
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 3))
        store.truncate_from(4)
        assert store.last_index == 3


def test_appends_must_continue_the_log(tmp_path):
    with DiskStorage.open(tmp_path) as store:
        with pytest.raises(ValueError):
            store.append(make(2, 3))
        store.append(make(1, 3))
        with pytest.raises(ValueError):
            store.append(make(3, 4))
        with pytest.raises(ValueError):
            store.append([Entry(4, 1), Entry(6, 1)])
        store.append(make(4, 4))  # a refused append does not poison the store
        assert store.last_index == 4


def test_snapshot_removes_the_segments_it_covers_and_keeps_a_partly_covered_one(tmp_path):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.append(make(1, 40))
    store.sync()
    firsts = [int(n.removesuffix(".seg")) for n in segments(store)]
    covered = next(f for f in firsts if f > 1) + 1  # inside the second segment
    store.save_snapshot(snap(covered, 1))
    left = [int(n.removesuffix(".seg")) for n in segments(store)]
    assert left[0] <= covered < left[1] if len(left) > 1 else left[0] <= covered
    assert left == [f for f in firsts if f >= left[0]] and firsts[0] not in left
    assert store.first_index == covered + 1
    store = reopen(store, segment_bytes=SMALL)
    assert store.entries == make(covered + 1, 40)
    assert store.snapshot == snap(covered, 1)
    store.close()


def test_snapshot_of_the_whole_log_leaves_no_segment_and_appends_continue(tmp_path):
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.append(make(1, 20))
    store.sync()
    store.save_snapshot(snap(20, 1))
    assert segments(store) == [] and store.entries == []
    assert (store.last_index, store.last_term) == (20, 1)
    store.append(make(21, 22))
    store.sync()
    store = reopen(store)
    assert store.entries == make(21, 22) and store.first_index == 21
    store.close()


@pytest.mark.parametrize(
    "log_last, snap_term",
    [(5, 1), (20, 9)],
    ids=["log ends before the snapshot", "log disagrees on the snapshot's term"],
)
def test_a_snapshot_from_the_leader_replaces_a_log_that_does_not_hold_its_last_entry(
    tmp_path, log_last, snap_term
):
    # §7 InstallSnapshot: "discard the entire log".
    store = DiskStorage.open(tmp_path, segment_bytes=SMALL)
    store.append(make(1, log_last, term=1))
    store.sync()
    store.save_snapshot(snap(10, snap_term))
    assert store.entries == [] and segments(store) == []
    assert store.last_index == 10 and store.last_term == snap_term
    with pytest.raises(ValueError):
        store.append(make(12, 12))
    store.append(make(11, 12, term=snap_term))
    store.sync()
    store = reopen(store)
    assert store.entries == make(11, 12, term=snap_term)
    store.close()


def test_a_snapshot_holding_the_log_entry_keeps_what_follows(tmp_path):
    # §7: "If existing log entry has same index and term as snapshot's last
    # included entry, retain log entries following it".
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 5, term=1) + make(6, 9, term=2))
        store.save_snapshot(snap(7, 2))
        assert store.entries == make(8, 9, term=2)


def test_older_snapshots_and_truncation_into_the_snapshot_are_refused(tmp_path):
    with DiskStorage.open(tmp_path) as store:
        store.append(make(1, 10))
        store.save_snapshot(snap(5, 1))
        with pytest.raises(ValueError):
            store.save_snapshot(snap(4, 1))
        with pytest.raises(ValueError):
            store.truncate_from(5)
        store.truncate_from(6)
        assert store.entries == [] and store.last_index == 5


def test_a_second_process_cannot_open_the_same_directory(tmp_path):
    with DiskStorage.open(tmp_path):
        with pytest.raises(StorageError, match="in use"):
            DiskStorage.open(tmp_path)
    DiskStorage.open(tmp_path).close()


def test_closed_store_refuses_writes(tmp_path):
    store = DiskStorage.open(tmp_path)
    store.close()
    store.close()
    with pytest.raises(StorageError, match="closed"):
        store.append(make(1, 1))


# --- a random history against a model --------------------------------------

_counter = itertools.count()

operations = st.lists(
    st.one_of(
        st.tuples(st.just("append"), st.integers(1, 12), st.booleans()),
        st.tuples(st.just("truncate"), st.integers(0, 15)),
        st.tuples(st.just("snapshot"), st.integers(0, 15), st.booleans()),
        st.tuples(st.just("sync")),
        st.tuples(st.just("reopen")),
    ),
    max_size=25,
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=operations, fsync=st.sampled_from(["always", "never"]))
def test_any_history_of_operations_reopens_to_the_model(tmp_path, ops, fsync):
    directory = tmp_path / str(next(_counter))
    store = DiskStorage.open(directory, fsync=fsync, segment_bytes=SMALL)
    model: list[Entry] = []  # entries after the snapshot
    floor, floor_term, term = 0, 0, 1
    try:
        for op in ops:
            last = floor + len(model)
            if op[0] == "append":
                _, count, new_term = op
                term += new_term
                batch = make(last + 1, last + count, term=term)
                store.append(batch)
                model += batch
            elif op[0] == "truncate":
                index = max(floor + 1, last + 1 - op[1])
                store.truncate_from(index)
                del model[index - floor - 1 :]
            elif op[0] == "snapshot":
                _, back, foreign = op
                if foreign:  # a leader's snapshot, ahead of our log or of another term
                    index, s_term = last + back, term + 1
                    term += 1
                    model = []
                else:
                    index = max(floor, last - back)
                    s_term = floor_term if index == floor else model[index - floor - 1].term
                    model = model[index - floor :]
                store.save_snapshot(snap(index, s_term))
                floor, floor_term = index, s_term
            elif op[0] == "sync":
                store.sync()
            else:
                store = reopen(store, fsync=fsync, segment_bytes=SMALL)
            assert store.entries == model
            assert store.first_index == floor + 1
        store = reopen(store, fsync=fsync, segment_bytes=SMALL)
        assert store.entries == model
        assert store.last_index == floor + len(model)
        if floor:
            assert store.snapshot.meta.last_included_index == floor
    finally:
        store.close()
