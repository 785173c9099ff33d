"""What the core tells of itself (rafting/raft/observations.py, issue 20
item 5): each vote it grants or refuses with the reason, each Pre-Vote or
election round it begins and how it ended, each AppendEntries the
consistency check refuses (Figure 2, AppendEntries receiver 2) and each
conflicting suffix it discards (receiver 3) -- in the Ready, with no clock
and no I/O -- and nothing at all on the path of a message that succeeds.
"""

import dataclasses
import random

import pytest

from rafting.raft import (
    AppendEntries, Entry, HardState, RaftNode, RaftSettings, RequestVote, RequestVoteResponse, Role,
)
from rafting.raft.observations import (
    AppendRejected, LogTruncated, Refusal, RoundEnded, RoundStarted, SteppedDown, VoteCast,
)
from tests.raft.harness import CONFIG, SETTINGS, Network, entries_of

NO_PRE_VOTE = RaftSettings(pre_vote=False)


def observed(net, node_id, kind=object):
    return [o for rd in net.readys[node_id] for o in rd.observations if isinstance(o, kind)]


def vote(term, candidate=2, last_index=1, last_term=0, pre_vote=False):
    return RequestVote(term=term, candidate_id=candidate, last_log_index=last_index, last_log_term=last_term,
                       pre_vote=pre_vote)


# --- votes -------------------------------------------------------------------


def test_a_granted_vote_is_observed_with_the_grant():
    net = Network()
    rd = net.step(1, 2, vote(1))
    assert rd.observations == [VoteCast(2, 1, False, True)]
    assert [m.vote_granted for _, m in rd.messages] == [True]


def test_a_vote_refused_for_a_stale_log_names_both_logs():
    """§5.4.1: the voter's last entry 4 of term 2 beats the candidate's 3 of term 2."""
    net = Network(logs={1: [1, 1, 2]}, terms=2)
    rd = net.step(1, 2, vote(3, last_index=3, last_term=2))
    [obs] = rd.observations
    assert (obs.granted, obs.reason, obs.term, obs.candidate) == (False, Refusal.STALE_LOG, 3, 2)
    assert obs.why == "its last entry 3 of term 2, ours 4 of term 2"


def test_a_second_candidate_in_a_term_is_refused_as_already_voted():
    net = Network(terms=1, votes={1: 3})
    rd = net.step(1, 2, vote(1))
    [obs] = rd.observations
    assert (obs.granted, obs.reason, obs.why) == (False, Refusal.ALREADY_VOTED, "voted for 3 in term 1")


def test_a_vote_of_an_older_term_is_refused_as_stale_term():
    net = Network(terms=3)
    rd = net.step(1, 2, vote(2, last_index=9, last_term=2))
    [obs] = rd.observations
    assert (obs.granted, obs.reason, obs.answered) == (False, Refusal.STALE_TERM, True)


def test_an_abstaining_node_refuses_as_abstaining():
    """lost_tail.py: a node that lost synced entries and cannot tell how far
    its log reached (lost_tail_index 0) grants no vote -- even to an up-to-date log."""
    node = RaftNode(1, SETTINGS, random.Random(0), initial_config=CONFIG,
                    hard_state=HardState(2, None, lost_tail_term=2), entries=entries_of([1, 2]))
    node.step(2, vote(3, last_index=9, last_term=2))
    [obs] = node.ready().observations
    assert (obs.granted, obs.reason) == (False, Refusal.ABSTAINING)


def test_a_vote_request_inside_the_leaders_lease_is_ignored_and_says_so():
    """Thesis §4.2.3: a follower that hears from a live leader neither moves
    to the asked-for term nor answers -- and observes that it did not."""
    net = Network()
    net.elect(1)
    rd = net.step(2, 3, vote(5, candidate=3, last_index=9, last_term=1))
    [obs] = rd.observations
    assert (obs.granted, obs.reason, obs.answered, obs.candidate, obs.term) == (False, Refusal.LEASE, False, 3, 5)
    assert "leader 1" in obs.why
    assert rd.messages == [] and net.nodes[2].term == 1


def test_a_pre_vote_for_a_term_not_ahead_of_ours_is_refused_so():
    net = Network(terms=2)
    rd = net.step(1, 2, vote(2, pre_vote=True))
    [obs] = rd.observations
    assert (obs.pre_vote, obs.granted, obs.reason) == (True, False, Refusal.TERM_NOT_AHEAD)


def test_a_pre_vote_granted_is_observed_as_a_pre_vote():
    net = Network()
    rd = net.step(1, 2, vote(1, pre_vote=True))
    assert rd.observations == [VoteCast(2, 1, True, True)]


# --- rounds ------------------------------------------------------------------


def test_a_won_pre_vote_round_then_a_won_election_are_each_begun_and_ended():
    """§9.6: a pre-candidate asks for term + 1; once a majority grants it,
    it campaigns for real -- four observations, in that order."""
    net = Network()
    net.elect(1, replicate=False)
    rounds = observed(net, 1, (RoundStarted, RoundEnded))
    assert rounds[0] == RoundStarted(1, True, False, (2, 3))
    assert isinstance(rounds[1], RoundEnded) and (rounds[1].pre_vote, rounds[1].won, rounds[1].term) == (True, True, 1)
    assert 1 in rounds[1].granted and len(rounds[1].granted) >= 2
    assert rounds[2] == RoundStarted(1, False, False, (2, 3))
    assert isinstance(rounds[3], RoundEnded) and (rounds[3].pre_vote, rounds[3].won) == (False, True)


def test_a_lost_election_names_who_refused():
    net = Network(settings=NO_PRE_VOTE, terms={1: 1, 2: 2, 3: 2}, votes={2: 3, 3: 3})
    net.campaign(1)
    net.deliver_all(pick=lambda e: isinstance(e.msg, (RequestVote, RequestVoteResponse)))
    [ended] = observed(net, 1, RoundEnded)
    assert ended == RoundEnded(2, False, False, (1,), (2, 3))
    refusals = observed(net, 2, VoteCast) + observed(net, 3, VoteCast)
    assert [o.reason for o in refusals] == [Refusal.ALREADY_VOTED] * 2


def test_a_round_that_is_not_decided_ends_unobserved():
    """A round whose answers are lost is not observed to end: the next
    timeout begins another (a RoundStarted), nothing claims an outcome."""
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    net.drop()
    net.campaign(1)
    assert [type(o) for o in observed(net, 1)] == [RoundStarted, RoundStarted]


# --- AppendEntries -----------------------------------------------------------


def append(term, prev, prev_term, entries=(), commit=0, leader=2):
    return AppendEntries(term=term, leader_id=leader, prev_log_index=prev, prev_log_term=prev_term,
                         entries=tuple(entries), leader_commit=commit)


def test_an_append_past_the_end_of_our_log_is_rejected_and_observed():
    net = Network(logs={1: [1]}, terms=1)
    rd = net.step(1, 2, append(1, 5, 1))
    assert rd.observations == [AppendRejected(2, 1, 5, 1, None, 2)]


def test_an_append_whose_previous_term_differs_is_rejected_with_ours():
    net = Network(logs={1: [1, 1]}, terms=2)
    rd = net.step(1, 2, append(2, 3, 2))
    assert rd.observations == [AppendRejected(2, 2, 3, 2, 1, 3)]


def test_an_append_of_an_older_term_is_rejected_as_stale():
    net = Network(logs={1: [1]}, terms=3)
    rd = net.step(1, 2, append(2, 2, 1))
    [obs] = rd.observations
    assert (obs.stale_term, obs.term, obs.leader) == (True, 2, 2)


def test_discarding_a_conflicting_suffix_is_observed_with_its_range():
    """§5.3 receiver 3: entries 3..4 (term 1) conflict with the leader's
    entry 3 of term 2: both go, and the observation says which."""
    net = Network(logs={1: [1, 1, 1]}, terms=2)
    rd = net.step(1, 2, append(2, 2, 1, [Entry(3, 2, data=b"x")]))
    assert rd.observations == [LogTruncated(3, 4, 1, 2, 2)]
    assert rd.truncate_from == 3


def test_steady_state_replication_observes_nothing():
    """A heartbeat or an accepted AppendEntries creates no observation:
    a swarm in steady state pays nothing for them."""
    net = Network()
    leader = net.elect(1)
    seen = {n: len(observed(net, n)) for n in net.nodes}
    for _ in range(3):
        leader_index = leader.propose(b"cmd")
        net.deliver_all()
        net.heartbeat(1)
    assert leader.commit_index >= leader_index
    assert {n: len(observed(net, n)) for n in net.nodes} == seen


# --- stepping down -----------------------------------------------------------


@pytest.mark.parametrize("adaptive", [False, True])
def test_a_leader_cut_off_steps_down_by_check_quorum_and_says_how_many_it_heard(adaptive):
    """Thesis §6.2: cut off as it is elected, the leader hears from no one
    in its first Check-Quorum period (fixed timeout) -- or, with the
    adaptive one, for the longest election timeout (rafting/raft/detector.py)."""
    settings = dataclasses.replace(SETTINGS, adaptive_timeout=adaptive)
    net = Network(settings=settings)
    leader = net.elect(1, replicate=False)
    net.isolate(1)
    for _ in range(settings.election_ticks_max if adaptive else settings.election_ticks_min):
        net.tick(1)
    assert leader.role is not Role.LEADER
    [down] = observed(net, 1, SteppedDown)
    within = "the longest election timeout" if adaptive else "an election timeout"
    assert down == SteppedDown(1, f"Check-Quorum: heard from 1 of 3 voters (ourselves included) within {within}")


def test_a_leader_that_hears_a_later_term_steps_down_naming_it():
    net = Network()
    net.elect(1)
    net.step(1, 3, append(7, 1, 0, leader=3))
    [down] = observed(net, 1, SteppedDown)
    assert down == SteppedDown(1, "node 3 is in a later term, 7")


def test_a_follower_that_moves_to_a_later_term_observes_no_step_down():
    net = Network()
    net.elect(1)
    net.step(2, 3, append(7, 1, 0, leader=3))
    assert observed(net, 2, SteppedDown) == []
