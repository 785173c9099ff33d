"""§5.3 Log replication, with Figure 2's AppendEntries receiver and the
leader's rules for nextIndex, matchIndex and commitIndex.

"The leader appends the command to its log as a new entry, then issues
AppendEntries RPCs in parallel to each of the other servers to replicate
the entry.  When the entry has been safely replicated ... the leader
applies the entry to its state machine."
"""

import pytest

from rafting.raft import AppendEntries, AppendEntriesResponse, Entry, RaftSettings
from tests.raft.harness import Network, terms_of


def ae(term, prev_log_index, prev_log_term, entries=(), leader_commit=0, leader_id=2):
    """An AppendEntries from node 2, entries given as (index, term) pairs."""
    return AppendEntries(term=term, leader_id=leader_id, prev_log_index=prev_log_index,
                         prev_log_term=prev_log_term,
                         entries=tuple(Entry(i, t, data=f"{i}@{t}".encode()) for i, t in entries),
                         leader_commit=leader_commit)


def replies(rd):
    return [m for _, m in rd.messages if isinstance(m, AppendEntriesResponse)]


# --- AppendEntries receiver --------------------------------------------------
# The follower, node 1, holds entries 2..5 of terms 1, 1, 2, 2 (index 1 is the
# founders' configuration, term 0).


def follower(term=2, log=(1, 1, 2, 2)):
    return Network(logs={1: list(log)}, terms=term)


def test_append_refused_for_stale_term():
    """AppendEntries receiver 1: "Reply false if term < currentTerm (§5.1)"
    -- with our term, so the stale leader steps down; nothing is written."""
    net = follower(term=3)
    rd = net.step(1, 2, ae(2, 5, 2, [(6, 2)]))
    assert replies(rd) == [AppendEntriesResponse(3, False)]
    assert rd.entries == [] and terms_of(net.nodes[1]) == [1, 1, 2, 2]
    assert net.nodes[1].leader_id is None


def test_append_refused_when_prev_entry_term_differs_with_conflict_hint():
    """AppendEntries receiver 2: "Reply false if log doesn't contain an entry
    at prevLogIndex whose term matches prevLogTerm" -- naming the term of
    the conflicting entry and the first index of that term (§5.3: "the
    follower can include the term of the conflicting entry and the first
    index it stores for that term")."""
    net = follower()
    rd = net.step(1, 2, ae(3, 5, 3, [(6, 3)]))
    assert replies(rd) == [AppendEntriesResponse(3, False, match_index=5, conflict_term=2, conflict_index=4)]
    assert rd.entries == [] and rd.truncate_from is None


def test_append_refused_when_log_too_short_with_conflict_hint():
    """AppendEntries receiver 2, when there is no entry at prevLogIndex at
    all: conflict_term is 0 and conflict_index the follower's last index + 1."""
    net = follower()
    rd = net.step(1, 2, ae(3, 8, 3, [(9, 3)]))
    assert replies(rd) == [AppendEntriesResponse(3, False, match_index=8, conflict_term=0, conflict_index=6)]
    assert rd.entries == []


@pytest.mark.parametrize("log", [(1, 1, 2, 2), (1, 1, 2, 2, 2, 2)])
def test_conflicting_entry_and_all_that_follow_are_deleted(log):
    """AppendEntries receiver 3: "If an existing entry conflicts with a new
    one (same index but different terms), delete the existing entry and all
    that follow it" -- announced as Ready.truncate_from."""
    net = follower(log=log)
    rd = net.step(1, 2, ae(3, 3, 1, [(4, 3)]))
    assert rd.truncate_from == 4
    assert [(e.index, e.term) for e in rd.entries] == [(4, 3)]
    assert terms_of(net.nodes[1]) == [1, 1, 3]
    assert [e.index for e in net.storage[1].entries] == [1, 2, 3, 4]
    assert replies(rd) == [AppendEntriesResponse(3, True, match_index=4)]


def test_new_entries_are_appended():
    """AppendEntries receiver 4: "Append any new entries not already in the
    log" -- they are in the Ready to persist, and acknowledged."""
    net = follower()
    rd = net.step(1, 2, ae(3, 5, 2, [(6, 3), (7, 3)]))
    assert [(e.index, e.term) for e in rd.entries] == [(6, 3), (7, 3)]
    assert rd.truncate_from is None
    assert terms_of(net.nodes[1]) == [1, 1, 2, 2, 3, 3]
    assert replies(rd) == [AppendEntriesResponse(3, True, match_index=7)]


@pytest.mark.parametrize("leader_commit, entries, expected", [
    (5, [(3, 2)], 3),          # the follower holds 4 and 5, but only 3 is known to match
    (2, [(3, 2)], 2),          # leaderCommit is the smaller
    (9, [(3, 2), (4, 2)], 4),
    (9, [], 2),                # a heartbeat at prevLogIndex 2 vouches for 2 only
])
def test_commit_index_is_min_of_leader_commit_and_last_new_entry(leader_commit, entries, expected):
    """AppendEntries receiver 5: "If leaderCommit > commitIndex, set
    commitIndex = min(leaderCommit, index of last new entry)" -- and the
    follower applies up to it."""
    net = follower(term=2, log=(2, 2, 2, 2))
    net.step(1, 2, ae(2, 2, 2, entries, leader_commit=leader_commit))
    net.flush()
    assert net.nodes[1].commit_index == expected
    assert [e.index for e in net.applied[1]] == list(range(1, expected + 1))


def test_duplicate_append_entries_is_idempotent():
    """AppendEntries receiver 3/4: an entry "already in the log" is neither
    rewritten nor truncated -- a duplicated message changes nothing and is
    acknowledged the same way."""
    net = follower()
    msg = ae(3, 5, 2, [(6, 3), (7, 3)])
    first = net.step(1, 2, msg)
    again = net.step(1, 2, msg)
    assert again.entries == [] and again.truncate_from is None
    assert replies(again) == replies(first) == [AppendEntriesResponse(3, True, match_index=7)]
    assert terms_of(net.nodes[1]) == [1, 1, 2, 2, 3, 3]


def test_old_reordered_append_entries_does_not_truncate():
    """AppendEntries receiver 3 deletes only on a *conflict*: an older
    AppendEntries from the same leader, delivered late, carries a prefix of
    what the follower already holds and must not cut off the newer entries."""
    net = follower()
    net.step(1, 2, ae(3, 5, 2, [(6, 3), (7, 3), (8, 3)]))
    rd = net.step(1, 2, ae(3, 5, 2, [(6, 3)]))
    assert rd.truncate_from is None and rd.entries == []
    assert terms_of(net.nodes[1]) == [1, 1, 2, 2, 3, 3, 3]
    assert [e.index for e in net.storage[1].entries] == list(range(1, 9))


# --- Leaders -----------------------------------------------------------------


def test_proposal_is_appended_replicated_and_applied_everywhere():
    """Leaders: "If command received from client: append entry to local log,
    respond after entry applied to state machine"; "If last log index >=
    nextIndex for a follower: send AppendEntries RPC with log entries
    starting at nextIndex"."""
    net = Network()
    leader = net.elect(1)
    index = leader.propose(b"set x 1")
    assert leader.log.entry(index).term == leader.term
    net.flush()
    net.deliver_all()
    net.heartbeat(1)
    for node_id in net.nodes:
        assert net.applied[node_id][-1] == leader.log.entry(index), node_id


def test_every_follower_learns_commit_within_one_tick_not_a_heartbeat():
    """node.py: "Tell followers with nothing else coming that the commit
    moved, so they apply within a tick of the leader." """
    net = Network()
    leader = net.elect(1)
    index = leader.propose(b"frame")
    net.flush()
    net.deliver_all()
    assert leader.commit_index == index
    net.tick(1)  # one tick of the leader, far short of a heartbeat
    net.deliver_all()
    assert {i: n.commit_index for i, n in net.nodes.items()} == {1: index, 2: index, 3: index}


# Figure 7, shifted one index (index 1 is the configuration entry): the
# leader of term 8 and the six follower logs (a)-(f).
FIGURE_7_LEADER = [1, 1, 1, 4, 4, 5, 5, 6, 6, 6]
FIGURE_7 = {
    "a": ([1, 1, 1, 4, 4, 5, 5, 6, 6], 1),        # missing entries: too short once
    "b": ([1, 1, 1, 4], 1),
    "c": ([1, 1, 1, 4, 4, 5, 5, 6, 6, 6, 6], 0),  # extra entry: overwritten by the no-op
    "d": ([1, 1, 1, 4, 4, 5, 5, 6, 6, 6, 7, 7], 0),
    "e": ([1, 1, 1, 4, 4, 4, 4], 2),              # too short, then one conflicting term
    "f": ([1, 1, 1, 2, 2, 2, 3, 3, 3, 3, 3], 2),  # two conflicting terms: one round trip each
}


@pytest.mark.parametrize("case", sorted(FIGURE_7))
def test_leader_brings_figure_7_follower_logs_into_line(case):
    """Leaders: "If AppendEntries fails because of log inconsistency:
    decrement nextIndex and retry" -- with §5.3's optimization, "one
    AppendEntries RPC will be required for each term with conflicting
    entries, rather than one RPC per entry"; in the end "the follower's log
    [is] consistent with the leader's" (Figure 7)."""
    log, rejections = FIGURE_7[case]
    net = Network(logs={1: FIGURE_7_LEADER, 2: log, 3: FIGURE_7_LEADER}, terms=7)
    leader = net.elect(1)
    assert leader.term == 8
    assert terms_of(net.nodes[2]) == FIGURE_7_LEADER + [8]
    refused = [e for e in net.sent_of(AppendEntriesResponse, src=2) if not e.msg.success]
    assert len(refused) == rejections
    net.heartbeat(1)
    assert net.nodes[2].commit_index == leader.commit_index == leader.log.last_index


@pytest.mark.parametrize("case, probes", [("e", [11, 8, 6]), ("f", [11, 7, 4])])
def test_fast_backtracking_skips_a_term_per_round_trip(case, probes):
    """§5.3: "the leader can decrement nextIndex to bypass all of the
    conflicting entries in that term" -- the prevLogIndex of each
    AppendEntries the leader sends to the follower, in Figure 7 (e) and (f)."""
    net = Network(logs={1: FIGURE_7_LEADER, 2: FIGURE_7[case][0], 3: FIGURE_7_LEADER}, terms=7)
    net.elect(1)
    assert [e.msg.prev_log_index for e in net.sent_of(AppendEntries, src=1, dst=2)] == probes


def test_appends_are_pipelined_up_to_max_inflight_and_batched():
    """Leaders: "send AppendEntries RPC with log entries starting at
    nextIndex" -- at most max_entries_per_message entries a message, and
    up to max_inflight messages unanswered before the leader waits."""
    settings = RaftSettings(max_entries_per_message=2, max_inflight=3)
    net = Network(settings=settings)
    leader = net.elect(1)
    for n in range(10):
        leader.propose(b"cmd %d" % n)
    net.flush()

    def to(dst):
        return [e for e in net.in_flight if e.dst == dst and isinstance(e.msg, AppendEntries)]

    for dst in (2, 3):
        sent = [e.msg for e in to(dst)]
        assert [m.prev_log_index for m in sent] == [2, 4, 6]
        assert [[x.index for x in m.entries] for m in sent] == [[3, 4], [5, 6], [7, 8]]
    # One acknowledgement frees one slot: exactly one more batch goes out.
    net.deliver(lambda e: e is to(2)[0])
    net.deliver(lambda e: e.src == 2)
    assert [m.msg.prev_log_index for m in to(2)] == [4, 6, 8]
    net.deliver_all()
    net.heartbeat(1)
    assert all(len(a) == 12 for a in net.applied.values())
