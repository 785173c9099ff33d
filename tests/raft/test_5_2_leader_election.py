"""§5.2 Leader election, with Figure 2's RequestVote receiver and its rules
for followers and candidates.

"Raft uses a heartbeat mechanism to trigger leader election ... If a
follower receives no communication over a period of time called the
election timeout, then it assumes there is no viable leader and begins an
election to choose a new leader."
"""

import random

import pytest

from rafting.raft import (
    AppendEntries, ClusterConfig, EntryKind, HardState, RaftSettings, RequestVote, RequestVoteResponse, Role,
)
from tests.raft.harness import SETTINGS, Network

NO_PRE_VOTE = RaftSettings(pre_vote=False)


def vote_replies(rd):
    return [(dst, m) for dst, m in rd.messages if isinstance(m, RequestVoteResponse)]


# --- Followers ---------------------------------------------------------------


@pytest.mark.parametrize("settings", [SETTINGS, RaftSettings(heartbeat_ticks=1, election_ticks_min=3,
                                                             election_ticks_max=5)])
def test_election_timeout_is_randomized_within_range(settings):
    """Followers: "If election timeout elapses without receiving AppendEntries
    RPC from current leader or granting vote to candidate: convert to
    candidate"; §5.2: "election timeouts are chosen randomly from a fixed
    interval" -- here [election_ticks_min, election_ticks_max)."""
    timeouts = []
    for seed in range(60):
        net = Network(seed=seed, settings=settings)
        node = net.nodes[1]
        ticks = 0
        while node.role is Role.FOLLOWER:
            net.tick(1)
            ticks += 1
            assert ticks < settings.election_ticks_max
        timeouts.append(ticks)
    assert min(timeouts) >= settings.election_ticks_min
    assert max(timeouts) < settings.election_ticks_max
    spread = settings.election_ticks_max - settings.election_ticks_min
    assert len(set(timeouts)) >= min(spread, 5)  # really random, not one fixed value


def test_timeout_makes_follower_a_pre_candidate():
    """Followers: on election timeout, "convert to candidate" -- first a
    pre-candidate, since Pre-Vote is on by default (thesis §9.6)."""
    net = Network()
    net.campaign(1)
    assert net.nodes[1].role is Role.PRE_CANDIDATE


def test_follower_hearing_from_leader_never_times_out():
    """Leaders: "send initial empty AppendEntries RPCs (heartbeat) to each
    server; repeat during idle periods to prevent election timeouts"."""
    net = Network(seed=3)
    leader = net.elect(1)
    term, asked = leader.term, len(net.sent_of(RequestVote))
    net.tick_all(10 * SETTINGS.election_ticks_max)
    assert net.leaders() == [1]
    assert [n.term for n in net.nodes.values()] == [term] * 3
    assert len(net.sent_of(RequestVote)) == asked


@pytest.mark.parametrize("reset_by", ["append_entries", "granted_vote"])
def test_election_timer_restarts_on_leader_contact_or_granted_vote(reset_by):
    """Followers: the timeout counts time "without receiving AppendEntries
    RPC from current leader or granting vote to candidate"."""
    settings = RaftSettings(heartbeat_ticks=1, election_ticks_min=10, election_ticks_max=12)
    net = Network(settings=settings)
    node = net.nodes[1]
    net.tick(1, 9)
    if reset_by == "append_entries":
        net.step(1, 2, AppendEntries(term=1, leader_id=2, prev_log_index=1, prev_log_term=0,
                                     entries=(), leader_commit=0))
    else:
        rd = net.step(1, 2, RequestVote(term=1, candidate_id=2, last_log_index=1, last_log_term=0))
        assert vote_replies(rd) == [(2, RequestVoteResponse(1, True))]
    net.tick(1, 9)  # 18 ticks in all: more than any timeout, but only 9 since the reset
    assert node.role is Role.FOLLOWER


# --- Candidates --------------------------------------------------------------


def test_candidate_increments_term_votes_for_itself_and_asks_everyone():
    """Candidates: "On conversion to candidate, start election: increment
    currentTerm, vote for self, reset election timer, send RequestVote RPCs
    to all other servers" -- the term and the self-vote are persisted in
    the Ready that sends the requests."""
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    node, rd = net.nodes[1], net.readys[1][-1]
    assert (node.role, node.term, node.voted_for) == (Role.CANDIDATE, 1, 1)
    assert rd.hard_state == HardState(1, 1)
    assert sorted(rd.messages) == [
        (2, RequestVote(term=1, candidate_id=1, last_log_index=1, last_log_term=0)),
        (3, RequestVote(term=1, candidate_id=1, last_log_index=1, last_log_term=0)),
    ]


def test_candidate_with_majority_becomes_leader():
    """Candidates: "If votes received from majority of servers: become
    leader" -- one other vote of three is enough; the third never answers."""
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    net.deliver_all(pick=lambda e: 3 not in (e.src, e.dst))
    assert net.nodes[1].role is Role.LEADER
    assert net.sent_of(RequestVote, dst=3) and not net.sent_of(RequestVoteResponse, src=3)


def test_candidate_refused_by_majority_does_not_become_leader():
    """§5.2: a candidate needs "votes from a majority of the servers in the
    full cluster for the same term"; servers that voted for another in that
    term refuse, and the next term brings fresh votes."""
    # 2 and 3 already voted for 3 in term 2 (as recovered from their disks).
    net = Network(settings=NO_PRE_VOTE, terms={1: 1, 2: 2, 3: 2}, votes={2: 3, 3: 3})
    node = net.nodes[1]
    net.campaign(1)
    assert node.term == 2
    net.deliver_all(pick=lambda e: isinstance(e.msg, (RequestVote, RequestVoteResponse)))
    assert [e.msg.vote_granted for e in net.sent_of(RequestVoteResponse, dst=1)] == [False, False]
    assert node.role is not Role.LEADER
    net.campaign(1)
    assert node.term == 3
    net.deliver_all(pick=lambda e: isinstance(e.msg, (RequestVote, RequestVoteResponse)))
    assert node.role is Role.LEADER


def test_candidate_becomes_follower_on_append_entries_from_new_leader():
    """Candidates: "If AppendEntries RPC received from new leader: convert to
    follower" -- a leader of the candidate's own term."""
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    node = net.nodes[1]
    net.step(1, 3, AppendEntries(term=node.term, leader_id=3, prev_log_index=1, prev_log_term=0,
                                 entries=(), leader_commit=0))
    assert (node.role, node.term, node.leader_id) == (Role.FOLLOWER, 1, 3)


def test_candidate_starts_new_election_on_timeout():
    """Candidates: "If election timeout elapses: start new election" --
    with a new term and new RequestVotes."""
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    net.drop()  # the votes are lost: a split vote, as far as node 1 can tell
    net.campaign(1)
    node = net.nodes[1]
    assert (node.role, node.term, node.voted_for) == (Role.CANDIDATE, 2, 1)
    assert {e.dst for e in net.sent_of(RequestVote) if e.msg.term == 2} == {2, 3}


# --- RequestVote receiver ----------------------------------------------------


def test_vote_refused_for_stale_term():
    """RequestVote receiver 1: "Reply false if term < currentTerm (§5.1)" --
    with our term, so the candidate steps down."""
    net = Network(terms=3)
    rd = net.step(1, 2, RequestVote(term=2, candidate_id=2, last_log_index=9, last_log_term=2))
    assert vote_replies(rd) == [(2, RequestVoteResponse(3, False))]
    assert (net.nodes[1].term, net.nodes[1].voted_for) == (3, None)
    assert rd.hard_state is None


def test_vote_granted_to_first_up_to_date_candidate_and_persisted_with_the_grant():
    """RequestVote receiver 2: "If votedFor is null or candidateId, and
    candidate's log is at least as up-to-date as receiver's log, grant
    vote"; persistent state is "updated on stable storage before responding
    to RPCs" -- the vote is in the hard_state of the very Ready whose
    messages carry the grant."""
    net = Network(logs={1: [1]}, terms=1)
    rd = net.step(1, 2, RequestVote(term=2, candidate_id=2, last_log_index=2, last_log_term=1))
    assert rd.hard_state == HardState(2, 2)
    assert vote_replies(rd) == [(2, RequestVoteResponse(2, True))]


def test_at_most_one_vote_per_term_even_across_restart():
    """RequestVote receiver 2: grant only "if votedFor is null or
    candidateId" -- so a server votes at most once in a term, the same
    candidate may ask again, and the vote survives a crash."""
    net = Network(logs={1: [1]}, terms=1)

    def ask(candidate):
        rd = net.step(1, candidate, RequestVote(term=2, candidate_id=candidate, last_log_index=2, last_log_term=1))
        [(dst, reply)] = vote_replies(rd)
        assert (dst, reply.term) == (candidate, 2)
        return reply.vote_granted

    assert ask(2) is True
    assert ask(3) is False
    assert ask(2) is True  # "or candidateId": the same candidate asking again
    net.restart(1)
    assert ask(3) is False
    assert net.nodes[1].voted_for == 2


# Receiver's log: entries 2..4 of terms 1, 1, 2 -- last index 4, last term 2.
@pytest.mark.parametrize("last_log_term, last_log_index, granted", [
    (3, 2, True),    # later last term wins, however short
    (1, 10, False),  # earlier last term loses, however long
    (2, 5, True),    # same last term, longer log
    (2, 4, True),    # same last term, same length: "at least as up-to-date"
    (2, 3, False),   # same last term, shorter log
])
def test_vote_granted_only_to_at_least_as_up_to_date_log(last_log_term, last_log_index, granted):
    """§5.4.1: "If the logs have last entries with different terms, then the
    log with the later term is more up-to-date.  If the logs end with the
    same term, then whichever log is longer is more up-to-date." """
    net = Network(logs={1: [1, 1, 2]}, terms=2)
    rd = net.step(1, 2, RequestVote(term=3, candidate_id=2, last_log_index=last_log_index,
                                    last_log_term=last_log_term))
    assert vote_replies(rd) == [(2, RequestVoteResponse(3, granted))]
    assert net.storage[1].hard_state == HardState(3, 2 if granted else None)


# --- Leaders -----------------------------------------------------------------


def test_new_leader_appends_noop_of_its_term_and_sends_it_to_everyone():
    """Leaders: "Upon election: send initial empty AppendEntries RPCs
    (heartbeat) to each server" -- here carrying a no-op of the new term
    (§8: "each leader commit a blank no-op entry into the log at the start
    of its term")."""
    net = Network()
    leader = net.elect(1, replicate=False)
    noop = leader.log.entry(leader.log.last_index)
    assert (noop.index, noop.term, noop.kind) == (2, leader.term, EntryKind.NOOP)
    firsts = {e.dst: e.msg for e in net.in_flight if isinstance(e.msg, AppendEntries)}
    assert set(firsts) == {2, 3}
    assert all(noop in m.entries for m in firsts.values())


def test_leader_sends_heartbeats_every_heartbeat_ticks():
    """Leaders: heartbeats "repeat during idle periods to prevent election
    timeouts (§5.2)" -- one round every heartbeat_ticks ticks, none between."""
    net = Network()
    net.elect(1)
    hb = SETTINGS.heartbeat_ticks
    net.tick(1)  # the first tick tells the followers that the no-op is committed
    net.deliver_all()
    for period in range(4):
        before = len(net.sent_of(AppendEntries, src=1))
        for _ in range(hb - 1 - (period == 0)):
            net.tick(1)
            net.deliver_all()
        assert len(net.sent_of(AppendEntries, src=1)) == before, f"early heartbeat in period {period}"
        net.tick(1)
        sent = net.sent_of(AppendEntries, src=1)[before:]
        assert sorted(e.dst for e in sent) == [2, 3]
        assert all(e.msg.entries == () for e in sent)
        net.deliver_all()


@pytest.mark.parametrize("seed", range(5))
def test_election_safety_under_random_partitions(seed):
    """Figure 3, Election Safety: "at most one leader can be elected in a
    given term" -- checked after every tick of a seeded run with nodes
    cut off and healed at random."""
    rng = random.Random(seed)
    net = Network(ids=range(1, 6), seed=seed, config=ClusterConfig(frozenset(range(1, 6))))
    leader_of_term: dict[int, int] = {}
    for _ in range(600):
        if rng.random() < 0.03:
            net.heal()
            for _ in range(rng.randrange(3)):
                net.isolate(rng.randrange(1, 6))
        net.tick_all()
        for node_id in net.leaders():
            term = net.nodes[node_id].term
            assert leader_of_term.setdefault(term, node_id) == node_id, f"two leaders in term {term}"
    assert len(leader_of_term) >= 2  # the run did hold elections
