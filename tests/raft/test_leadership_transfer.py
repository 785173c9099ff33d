"""Leadership transfer (thesis §3.10).

"1. The prior leader stops accepting new client requests.
 2. The prior leader fully updates the target server's log to match its
    own, using the normal log replication mechanism.
 3. The prior leader sends a TimeoutNow request to the target server.  This
    request has the same effect as the target server's election timer
    firing: the target server starts a new election (incrementing its term
    and becoming a candidate)."
"If the transfer does not complete within about one election timeout, the
prior leader aborts the transfer and resumes accepting client requests."
"""

import pytest

from rafting.raft import AppendEntriesResponse, NotLeader, RequestVote, Role, TimeoutNow
from tests.raft.harness import SETTINGS, Network, terms_of


def test_transfer_to_up_to_date_follower_elects_it_in_the_next_term_at_once():
    """§3.10 step 3: a target already up to date gets TimeoutNow straight
    away and wins the next term -- no tick needed, and its RequestVotes get
    past the lease of servers that just heard from the leader."""
    net = Network()
    leader = net.elect(1)
    term = leader.term
    leader.transfer_leadership(3)
    net.flush()
    assert [(e.dst, e.msg) for e in net.in_flight] == [(3, TimeoutNow(term, 1))]
    net.deliver_all()
    assert net.leaders() == [3]
    assert net.nodes[3].term == term + 1
    assert (leader.role, leader.leader_id) == (Role.FOLLOWER, 3)
    asked = [e.msg for e in net.sent_of(RequestVote, src=3)]
    assert asked and all(m.transfer and not m.pre_vote for m in asked)


def test_proposals_refused_during_transfer():
    """§3.10 step 1: "The prior leader stops accepting new client requests"
    -- NotLeader, pointing at the target."""
    net = Network()
    leader = net.elect(1)
    net.isolate(3)  # the transfer cannot finish
    leader.transfer_leadership(3)
    with pytest.raises(NotLeader) as refused:
        leader.propose(b"x")
    assert refused.value.leader_hint == 3


def test_transfer_to_lagging_follower_first_catches_it_up():
    """§3.10 step 2: "The prior leader fully updates the target server's log
    to match its own" -- TimeoutNow goes out only once the target has
    acknowledged the leader's last entry, so the target can win and no
    entry is lost."""
    net = Network()
    leader = net.elect(1)
    net.isolate(3)
    for n in range(5):
        leader.propose(b"cmd %d" % n)
        net.flush()
    net.deliver_all()  # node 2 has them; what went to node 3 is lost
    net.heal()
    last, term = leader.log.last_index, leader.term
    assert net.nodes[3].log.last_index < last
    leader.transfer_leadership(3)
    for ticks in range(SETTINGS.election_ticks_min):
        if net.leaders() == [3]:
            break
        net.tick_all()
    assert net.leaders() == [3] and net.nodes[3].term == term + 1
    # Lost AppendEntries are resent from a heartbeat that finds the follower
    # made no progress since the one before: within two heartbeat periods.
    assert ticks <= 2 * SETTINGS.heartbeat_ticks
    first_timeout_now = next(i for i, e in enumerate(net.sent) if isinstance(e.msg, TimeoutNow))
    caught_up = [i for i, e in enumerate(net.sent) if e.src == 3 and isinstance(e.msg, AppendEntriesResponse)
                 and e.msg.success and e.msg.match_index == last]
    assert caught_up and caught_up[0] < first_timeout_now
    net.heartbeat(3)
    assert terms_of(net.nodes[3])[:last - 1] == terms_of(leader)[:last - 1]
    assert all(len(a) == last + 1 for a in net.applied.values())  # + the new leader's no-op


def test_transfer_abandoned_after_an_election_timeout():
    """§3.10: "If the transfer does not complete within about one election
    timeout, the prior leader aborts the transfer and resumes accepting
    client requests." """
    net = Network()
    leader = net.elect(1)
    net.isolate(3)
    leader.transfer_leadership(3)
    net.tick_all(SETTINGS.election_ticks_min - 1)
    with pytest.raises(NotLeader):
        leader.propose(b"too early")
    net.tick_all()
    assert leader.role is Role.LEADER
    index = leader.propose(b"resumed")
    net.flush()
    net.deliver_all()
    assert leader.commit_index == index


def test_transfer_only_from_the_leader():
    """Only the leader can hand over leadership; a follower says who can."""
    net = Network()
    net.elect(1)
    with pytest.raises(NotLeader) as refused:
        net.nodes[2].transfer_leadership(3)
    assert refused.value.leader_hint == 1


def test_with_no_target_the_most_caught_up_other_voter_is_chosen():
    """`transfer` without a node: the leader picks the voter that needs the
    least catching up (node 3 missed what node 2 has), and says which."""
    net = Network()
    leader = net.elect(1)
    net.isolate(3)
    leader.propose(b"only 1 and 2 have it")
    net.flush()
    net.deliver_all()
    net.heal()
    assert leader.progress[2].match > leader.progress[3].match
    assert leader.transfer_leadership() == 2
    net.flush()
    net.deliver_all()
    assert net.leaders() == [2]


def test_a_leader_term_begins_when_an_entry_of_its_own_term_commits():
    """The agent drives frames only once the new leader's no-op committed
    (§5.4.2: only then is everything before it known to be committed)."""
    net = Network()
    leader = net.elect(1, replicate=False)
    assert not leader.term_started
    net.deliver_all()
    assert leader.term_started
    assert not any(n.term_started for n in net.nodes.values() if n is not leader)
