"""Pre-Vote (thesis §9.6) and Check-Quorum with its leader lease (thesis
§6.2, §4.2.3).

§9.6: "the Pre-Vote algorithm ... a candidate would first ask other servers
whether its log was up-to-date enough to get their vote.  Only if the
candidate believed it could get votes from a majority of the cluster would
it increment its term and start a normal election."
§6.2: "a leader steps down if an election timeout elapses without a
successful round of heartbeats to a majority of its cluster".
§4.2.3: "if a server receives a RequestVote request within the minimum
election timeout of hearing from a current leader, it does not update its
term or grant its vote."
"""

import pytest

from rafting.raft import HardState, RaftSettings, RequestVote, RequestVoteResponse, Role
from tests.raft.harness import SETTINGS, Network, terms_of

VOTES = (RequestVote, RequestVoteResponse)
FIXED = RaftSettings(adaptive_timeout=False)  # the paper's fixed timeout: Check-Quorum once a period


def votes_only(e):
    return isinstance(e.msg, VOTES)


# --- Pre-Vote ----------------------------------------------------------------


def test_pre_candidate_does_not_increment_its_term():
    """§9.6: a pre-candidate asks for term + 1 without taking it: no new
    term, no vote, nothing to persist."""
    net = Network()
    net.campaign(1)
    node = net.nodes[1]
    assert (node.role, node.term, node.voted_for) == (Role.PRE_CANDIDATE, 0, None)
    assert all(rd.hard_state is None for rd in net.readys[1])
    assert net.storage[1].hard_state == HardState(0, None)
    assert sorted((e.dst, e.msg) for e in net.sent_of(RequestVote)) == [
        (2, RequestVote(term=1, candidate_id=1, last_log_index=1, last_log_term=0, pre_vote=True)),
        (3, RequestVote(term=1, candidate_id=1, last_log_index=1, last_log_term=0, pre_vote=True)),
    ]


def test_pre_vote_grant_changes_nothing_on_the_voter():
    """§9.6: a pre-vote is answered as the vote would be, but the voter
    neither records a vote nor moves to the asked-for term."""
    net = Network()
    rd = net.step(2, 1, RequestVote(term=1, candidate_id=1, last_log_index=1, last_log_term=0, pre_vote=True))
    assert [m for _, m in rd.messages] == [RequestVoteResponse(1, True, pre_vote=True)]
    assert rd.hard_state is None
    assert (net.nodes[2].term, net.nodes[2].voted_for) == (0, None)


def test_won_pre_vote_starts_a_real_election_for_the_next_term():
    """§9.6: "Only if the candidate believed it could get votes from a
    majority ... would it increment its term and start a normal election"
    -- the pre-vote round costs no term: the leader is of term 1."""
    net = Network()
    leader = net.elect(1)
    assert leader.term == 1
    real = [e.msg for e in net.sent_of(RequestVote, src=1) if not e.msg.pre_vote]
    assert {m.term for m in real} == {1}


def test_lost_pre_vote_leaves_every_term_alone():
    """§9.6: a server whose log is behind cannot even win the pre-vote, so
    no one's term moves."""
    net = Network(logs={1: [1, 1], 2: [1, 1], 3: [1]}, terms=1)
    net.campaign(3)
    net.deliver_all()
    net.campaign(3)  # timing out again: another pre-vote, still term 1
    net.deliver_all()
    assert [n.term for n in net.nodes.values()] == [1, 1, 1]
    assert {e.msg.pre_vote for e in net.sent_of(RequestVote, src=3)} == {True}


def isolate_and_rejoin(settings, ticks=100):
    net = Network(settings=settings, seed=7)
    leader = net.elect(1)
    term = leader.term
    net.isolate(3)
    net.tick_all(ticks)
    for n in range(3):
        leader.propose(b"while 3 was away %d" % n)
    net.tick_all(settings.heartbeat_ticks)
    net.heal()
    net.tick_all(2 * settings.election_ticks_max)
    return net, term


def test_rejoining_partitioned_node_does_not_disrupt_the_leader():
    """§9.6: "Pre-Vote ... prevent[s] a server that rejoins the cluster
    after a partition from disrupting it" -- the isolated node times out
    again and again, but never raises its term, so on rejoining it simply
    follows the leader and catches up."""
    net, term = isolate_and_rejoin(SETTINGS)
    assert net.leaders() == [1]
    assert [n.term for n in net.nodes.values()] == [term] * 3
    assert len({e.msg.term for e in net.sent_of(RequestVote, src=3)}) == 1  # it asked, many times
    assert net.nodes[3].leader_id == 1
    assert terms_of(net.nodes[3]) == terms_of(net.nodes[1])


def test_without_pre_vote_a_rejoining_node_disrupts_the_leader():
    """The problem §9.6 solves, for contrast: without Pre-Vote the isolated
    node raises its term at every timeout, and when it rejoins the leader
    must step down."""
    net, term = isolate_and_rejoin(RaftSettings(pre_vote=False))
    assert max(n.term for n in net.nodes.values()) > term + 1


@pytest.mark.parametrize("pre_vote", [True, False])
def test_votes_refused_while_in_touch_with_a_leader(pre_vote):
    """§4.2.3 (the lease that Check-Quorum makes safe): a follower that
    heard from its leader less than election_ticks_min ago neither grants a
    (pre-)vote nor adopts the candidate's term -- even for the best log;
    once that long has passed without a word, it does."""
    net = Network()
    leader = net.elect(1)
    follower = net.nodes[2]
    term, vote = leader.term, follower.voted_for
    ask = RequestVote(term=term + 1, candidate_id=3, last_log_index=99, last_log_term=term, pre_vote=pre_vote)
    rd = net.step(2, 3, ask)
    assert not any(isinstance(m, RequestVoteResponse) for _, m in rd.messages)
    assert (follower.term, follower.voted_for, follower.leader_id) == (term, vote, 1)
    net.isolate(1)
    net.tick(2, SETTINGS.election_ticks_min)  # nothing from the leader since
    rd = net.step(2, 3, ask)
    assert [(dst, m) for dst, m in rd.messages if isinstance(m, RequestVoteResponse)] == [
        (3, RequestVoteResponse(term + 1, True, pre_vote))]
    assert follower.term == (term if pre_vote else term + 1)


# --- Check-Quorum ------------------------------------------------------------


def test_leader_cut_off_from_majority_steps_down_within_election_ticks_min():
    """§6.2: "a leader steps down if an election timeout elapses without a
    successful round of heartbeats to a majority of its cluster" -- a
    leader cut off as it is elected has heard from no one in its first
    Check-Quorum period, and is a follower by its end (the fixed timeout)."""
    net = Network(settings=FIXED)
    leader = net.elect(1, replicate=False)
    net.isolate(1)
    for tick in range(1, FIXED.election_ticks_min + 1):
        net.tick(1)
        net.deliver_all()
        if leader.role is not Role.LEADER:
            break
    assert (leader.role, leader.leader_id) == (Role.FOLLOWER, None)
    assert tick <= FIXED.election_ticks_min


@pytest.mark.parametrize("after", range(0, FIXED.election_ticks_min, 2))
def test_leader_cut_off_at_any_moment_steps_down_by_the_next_check(after):
    """§6.2 checked once a period of election_ticks_min ticks: the period in
    which the leader last heard from a majority still counts, so a leader
    cut off `after` ticks into its term steps down at the end of the
    following period -- at most 2 * election_ticks_min ticks later."""
    net = Network(settings=FIXED)
    leader = net.elect(1)
    net.tick_all(after)
    net.isolate(1)
    for tick in range(1, 2 * FIXED.election_ticks_min + 1):
        net.tick(1)
        net.deliver_all()
        if leader.role is not Role.LEADER:
            break
    assert leader.role is Role.FOLLOWER
    assert after + tick <= 2 * FIXED.election_ticks_min


@pytest.mark.parametrize("after", range(0, SETTINGS.election_ticks_max, 3))
def test_adaptive_leader_steps_down_once_a_majority_was_silent_for_the_ceiling(after):
    """§6.2 with the adaptive timeout, judged every tick: a leader steps down
    exactly when a majority (itself included) has been silent for
    election_ticks_max -- the longest any follower's detector waits, so it
    never leaves followers that still trust it -- and not a tick before."""
    assert SETTINGS.adaptive_timeout
    net = Network()
    leader = net.elect(1)
    net.tick_all(after)
    net.isolate(1)
    quorum = leader.config.quorum()
    for _ in range(2 * SETTINGS.election_ticks_max):
        heard = sorted((leader.now - pr.heard_at for pr in leader.progress.values()))
        silence = heard[quorum - 2] + 1  # the majority's, at the coming tick (the leader is one of it)
        net.tick(1)
        net.deliver_all()
        assert (leader.role is Role.LEADER) == (silence < SETTINGS.election_ticks_max)
        if leader.role is not Role.LEADER:
            break
    assert (leader.role, leader.leader_id) == (Role.FOLLOWER, None)


def test_leader_in_touch_with_majority_stays_leader():
    """Check-Quorum counts the leader itself: with one of two followers
    gone, it still hears from a majority and keeps leading."""
    net = Network()
    leader = net.elect(1)
    net.isolate(3)
    net.tick_all(10 * SETTINGS.election_ticks_min)
    assert leader.role is Role.LEADER and net.nodes[2].leader_id == 1


def test_without_check_quorum_isolated_leader_stays_leader():
    """For contrast: with check_quorum off the cut-off leader never notices."""
    net = Network(settings=RaftSettings(check_quorum=False))
    leader = net.elect(1)
    net.isolate(1)
    net.tick(1, 10 * SETTINGS.election_ticks_min)
    assert leader.role is Role.LEADER
