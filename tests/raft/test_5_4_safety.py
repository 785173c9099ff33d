"""§5.4 Safety: the election restriction (§5.4.1), committing entries from
previous terms (§5.4.2, Figure 8), and the properties of Figure 3.

"Raft never commits log entries from previous terms by counting replicas.
Only log entries from the leader's current term are committed by counting
replicas; once an entry from the current term has been committed in this
way, then all prior entries are committed indirectly because of the Log
Matching Property."
"""

import random

import pytest

from rafting.raft import AppendEntriesResponse, ClusterConfig, RaftSettings, RequestVoteResponse, Role
from tests.raft.harness import Network, terms_of

# The paper's bare algorithm, and one entry per AppendEntries so that an old
# entry can reach a majority before the leader's no-op does.
PAPER = RaftSettings(pre_vote=False, check_quorum=False, max_entries_per_message=1)
FIVE = ClusterConfig(frozenset({1, 2, 3, 4, 5}))


def figure_8_c():
    """Figure 8 (c), shifted one index: S1, leader of term 4, has sent its
    term-2 entry (index 3) to S2 and S3 -- a majority -- and heard them
    acknowledge it, while its no-op (index 4) is still on the way.  S5 holds
    a term-3 entry at index 3 from its own term as leader; S4 and S5 cannot
    hear S1."""
    net = Network(ids=range(1, 6), settings=PAPER, config=FIVE, terms=3, votes={3: 5, 4: 5, 5: 5},
                  logs={1: [1, 2], 2: [1], 3: [1], 4: [1], 5: [1, 3]})
    net.cut(1, 4)
    net.cut(1, 5)
    s1 = net.elect(1, replicate=False)
    assert s1.term == 4
    net.deliver()  # S2, S3 refuse AppendEntries(prev 3): their logs are too short
    net.deliver()  # S1 backs up and sends index 3 (term 2) alone
    net.deliver()  # S2 and S3 append it and acknowledge
    net.deliver()  # S1 hears both: index 3 is on S1, S2, S3; the no-op goes out
    acks = {e.src: e.msg.match_index for e in net.sent_of(AppendEntriesResponse, dst=1) if e.msg.success}
    assert acks == {2: 3, 3: 3}
    assert [terms_of(net.nodes[i]) for i in (1, 2, 3)] == [[1, 2, 4], [1, 2], [1, 2]]
    return net


def test_figure_8_old_term_entry_on_majority_is_not_committed():
    """§5.4.2 / Leaders: "If there exists an N such that N > commitIndex, a
    majority of matchIndex[i] >= N, and log[N].term == currentTerm: set
    commitIndex = N" -- in Figure 8 (c) the term-2 entry is on a majority,
    but it is not of term 4, so S1 does not commit it; and rightly, for in
    (d) S5 is elected and overwrites it."""
    net = figure_8_c()
    s1 = net.nodes[1]
    assert s1.commit_index < 3
    assert all(e.index < 3 for e in net.applied[1])
    # (d): S1 crashes; S5 is elected in term 5 with votes from S2, S3, S4.
    net.isolate(1)
    s5 = net.elect(5)
    assert s5.term == 5
    net.heartbeat(5)
    for i in (2, 3, 4, 5):
        assert terms_of(net.nodes[i]) == [1, 3, 5], i
    assert not any(e.index == 3 and e.term == 2 for applied in net.applied.values() for e in applied)


def test_figure_8_old_term_entry_commits_with_current_term_entry():
    """§5.4.2: "once an entry from the current term has been committed in
    this way, then all prior entries are committed indirectly" -- Figure 8
    (e): S1 replicates an entry of term 4 to a majority, and the term-2
    entry before it is committed with it."""
    net = figure_8_c()
    s1 = net.nodes[1]
    net.deliver_all()
    assert s1.commit_index == 4
    assert [(e.index, e.term) for e in net.applied[1]][-2:] == [(3, 2), (4, 4)]
    # Now S5 can never win: a majority holds a log more up to date than its.
    net.isolate(1)
    net.campaign(5)
    net.deliver_all()
    assert net.nodes[5].role is not Role.LEADER
    assert not any(e.msg.vote_granted for e in net.sent_of(RequestVoteResponse, dst=5) if e.msg.term == 5)


@pytest.mark.parametrize("pre_vote", [True, False])
def test_candidate_with_stale_log_cannot_win(pre_vote):
    """§5.4.1: "The RequestVote RPC implements this restriction: the RPC
    includes information about the candidate's log, and the voter denies
    its vote if its own log is more up-to-date than that of the candidate."
    """
    net = Network(settings=RaftSettings(pre_vote=pre_vote), logs={1: [1, 1], 2: [1, 1], 3: [1]}, terms=1)
    net.campaign(3)
    net.deliver_all()
    assert net.nodes[3].role is not Role.LEADER
    answers = net.sent_of(RequestVoteResponse, dst=3)
    assert len(answers) == 2 and not any(e.msg.vote_granted for e in answers)
    if pre_vote:
        assert [n.term for n in net.nodes.values()] == [1, 1, 1]  # a failed pre-vote costs no term


@pytest.mark.parametrize("seed", range(6))
def test_leader_completeness(seed):
    """Figure 3, Leader Completeness: "If a log entry is committed in a given
    term, then that entry will be present in the logs of the leaders for all
    higher-numbered terms" -- the leader dies right after committing an
    entry that only one follower has; whichever follower times out first,
    only that one can take over."""
    net = Network(seed=seed)
    leader = net.elect(1)
    net.isolate(3)
    index = leader.propose(b"committed on 1 and 2 only")
    net.flush()
    net.deliver_all()
    assert leader.commit_index == index
    net.heal()
    net.isolate(1)
    for _ in range(200):
        net.tick_all()
        if set(net.leaders()) - {1}:
            break
    assert set(net.leaders()) - {1} == {2}
    net.tick_all(net.settings.heartbeat_ticks)
    assert net.nodes[3].log.entry(index) == leader.log.entry(index)


@pytest.mark.parametrize("seed", range(5))
def test_figure_3_properties_under_random_partitions(seed):
    """Figure 3: Log Matching ("if two logs contain an entry with the same
    index and term, then the logs are identical in all entries up through
    the given index"), Leader Completeness, and State Machine Safety ("if a
    server has applied a log entry at a given index to its state machine,
    no other server will ever apply a different log entry for the same
    index") -- checked every tick of a seeded run with partitions and
    proposals."""
    rng = random.Random(seed)
    net = Network(ids=range(1, 6), seed=seed, config=FIVE)
    applied: dict[int, object] = {}  # index -> the entry applied there
    by_term: dict[int, int] = {}  # index -> a term no earlier than the one that committed it
    seen = {i: 0 for i in net.nodes}
    leaders: set[tuple[int, int]] = set()
    for _ in range(800):
        if rng.random() < 0.03:
            net.heal()
            for _ in range(rng.randrange(3)):
                net.isolate(rng.randrange(1, 6))
        for node_id in net.leaders():
            if rng.random() < 0.3:
                net.nodes[node_id].propose(b"%d" % rng.randrange(1000))
        net.tick_all()
        newest = max(n.term for n in net.nodes.values())
        for node_id, entries in net.applied.items():
            for entry in entries[seen[node_id]:]:
                assert applied.setdefault(entry.index, entry) == entry, f"two entries applied at {entry.index}"
                by_term.setdefault(entry.index, newest)
            seen[node_id] = len(entries)
        logs = [n.log for n in net.nodes.values()]
        for a in logs:
            for b in logs:
                for index in range(min(a.last_index, b.last_index), 0, -1):
                    if a.term_at(index) == b.term_at(index):
                        assert a.slice(1, index + 1) == b.slice(1, index + 1), "log matching"
                        break
        for node_id in net.leaders():
            node = net.nodes[node_id]
            if (node_id, node.term) in leaders:
                continue
            leaders.add((node_id, node.term))
            for index, entry in applied.items():
                if by_term[index] < node.term:  # committed in an earlier term
                    assert index <= node.log.last_index and node.log.entry(index) == entry, (
                        f"leader {node_id} of term {node.term} lacks committed entry {index}")
    assert len(applied) > 20 and len(leaders) >= 2  # the run did make progress and change leaders
