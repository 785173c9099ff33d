"""Issue 9 item 2: one batch of messages must never yield a Ready whose parts
contradict each other.  Two frames in one TCP read -- an AppendEntries that
truncates at t, then an InstallSnapshot through S >= t -- used to make the
Ready say "save the snapshot, then truncate at t" (inside the snapshot), which
the real storage refuses."""

import random

from rafting.raft import (
    AppendEntries, ClusterConfig, Entry, HardState, InstallSnapshot, RaftNode, RaftSettings,
)
from rafting.storage import DiskStorage
from tests.raft.harness import CONFIG, entries_of


def test_truncation_and_snapshot_in_one_ready_do_not_contradict(tmp_path):
    # Follower 1 holds entries 2..6 of term 1, durable; leader 2 of term 2 has
    # a different suffix from index 4 and a snapshot through index 7.
    log = entries_of([1, 1, 1, 1, 1])
    store = DiskStorage.open(tmp_path / "raft")
    store.save_hard_state(HardState(2, None))
    store.append(log)
    store.sync()
    node = RaftNode(1, RaftSettings(), random.Random(1), initial_config=CONFIG,
                    hard_state=store.hard_state, entries=list(store.entries))
    new = (Entry(4, 2, data=b"4@2"), Entry(5, 2, data=b"5@2"))
    node.step(2, AppendEntries(2, 2, 3, 1, new, 0))  # truncates at 4
    node.step(2, InstallSnapshot(2, 2, 7, 2, CONFIG, 0, b"state@7", True))
    rd = node.ready()
    if rd.snapshot is not None and rd.truncate_from is not None:
        assert rd.truncate_from > rd.snapshot.meta.last_included_index, (
            f"the Ready truncates at {rd.truncate_from}, inside the snapshot through "
            f"{rd.snapshot.meta.last_included_index} it also hands out")
    store.persist(rd)  # raised ValueError before the fix
    node.advance(rd)
    assert store.snapshot.meta.last_included_index == 7
    assert store.last_index == 7 and node.log.last_index == 7
    # The next batch follows the log, in memory and on disk alike.
    node.step(2, AppendEntries(2, 2, 7, 2, (Entry(8, 2, data=b"8@2"),), 7))
    rd = node.ready()
    store.persist(rd)
    node.advance(rd)
    assert store.last_index == node.log.last_index == 8
    store.close()


def test_snapshot_matching_the_new_suffix_keeps_it_after_a_truncation(tmp_path):
    """The same batch, but the snapshot ends inside the entries just appended:
    the entries after it survive, in memory and on disk."""
    store = DiskStorage.open(tmp_path / "raft")
    store.save_hard_state(HardState(2, None))
    store.append(entries_of([1, 1, 1, 1, 1]))
    store.sync()
    node = RaftNode(1, RaftSettings(), random.Random(1), initial_config=CONFIG,
                    hard_state=store.hard_state, entries=list(store.entries))
    new = tuple(Entry(i, 2, data=f"{i}@2".encode()) for i in range(4, 9))
    node.step(2, AppendEntries(2, 2, 3, 1, new, 0))  # truncates at 4, appends 4..8
    node.step(2, InstallSnapshot(2, 2, 6, 2, CONFIG, 0, b"state@6", True))
    rd = node.ready()
    store.persist(rd)
    node.advance(rd)
    assert [e.index for e in store.entries] == [7, 8] == [e.index for e in node.log.entries]
    assert [e.term for e in store.entries] == [2, 2]
    store.close()
