"""§5.1 Raft basics, and Figure 2's "Rules for Servers: All Servers".

"Current terms are exchanged whenever servers communicate; if one server's
current term is smaller than the other's, then it updates its current term
to the larger value.  If a candidate or leader discovers that its term is
out of date, it immediately reverts to follower state."
"""

import pytest

from rafting.raft import (
    AppendEntries, AppendEntriesResponse, Entry, HardState, NotLeader, RaftSettings, RequestVote,
    RequestVoteResponse, Role,
)
from tests.raft.harness import Network

NO_PRE_VOTE = RaftSettings(pre_vote=False)


def test_servers_start_as_followers():
    """§5.1: "When servers start up, they begin as followers." """
    net = Network()
    assert [n.role for n in net.nodes.values()] == [Role.FOLLOWER] * 3
    assert [n.term for n in net.nodes.values()] == [0, 0, 0]


def test_follower_adopts_higher_term_from_append_entries():
    """All servers: "If RPC request or response contains term T >
    currentTerm: set currentTerm = T, convert to follower" -- and the new
    term is persisted with no vote."""
    net = Network(terms=1, votes={1: 3})
    rd = net.step(1, 2, AppendEntries(term=4, leader_id=2, prev_log_index=1, prev_log_term=0,
                                      entries=(), leader_commit=0))
    node = net.nodes[1]
    assert (node.role, node.term, node.leader_id) == (Role.FOLLOWER, 4, 2)
    assert rd.hard_state == HardState(4, None)


def test_follower_adopts_higher_term_from_request_vote():
    """All servers: a RequestVote of a later term updates currentTerm (here
    no leader is known, so no lease holds the request back)."""
    net = Network()
    net.step(1, 2, RequestVote(term=5, candidate_id=2, last_log_index=1, last_log_term=0))
    assert net.nodes[1].term == 5
    assert net.storage[1].hard_state.term == 5


def test_candidate_reverts_to_follower_on_higher_term_response():
    """§5.1: "If a candidate ... discovers that its term is out of date, it
    immediately reverts to follower state." """
    net = Network(settings=NO_PRE_VOTE)
    net.campaign(1)
    assert (net.nodes[1].role, net.nodes[1].term) == (Role.CANDIDATE, 1)
    net.step(1, 2, RequestVoteResponse(term=7, vote_granted=False))
    assert (net.nodes[1].role, net.nodes[1].term) == (Role.FOLLOWER, 7)
    assert net.storage[1].hard_state == HardState(7, None)


def test_leader_reverts_to_follower_on_higher_term_response():
    """§5.1: "If a ... leader discovers that its term is out of date, it
    immediately reverts to follower state." """
    net = Network()
    leader = net.elect(1)
    term = leader.term
    net.step(1, 2, AppendEntriesResponse(term=term + 1, success=False))
    assert (leader.role, leader.term, leader.leader_id) == (Role.FOLLOWER, term + 1, None)


def test_committed_entries_are_applied_in_order_exactly_once():
    """All servers: "If commitIndex > lastApplied: increment lastApplied,
    apply log[lastApplied] to state machine" -- each committed entry comes
    out in exactly one Ready's `committed`, in log order, on every server."""
    net = Network()
    leader = net.elect(1)
    for batch in range(4):
        for n in range(batch + 1):
            leader.propose(f"cmd {batch}.{n}".encode())
        net.flush()
        net.deliver_all()
    net.heartbeat(1)  # a follower that acknowledged late learns the last commit here
    last = leader.log.last_index
    assert last == 2 + 10  # bootstrap configuration, no-op, ten commands
    for node_id in net.nodes:
        out = [e for rd in net.readys[node_id] for e in rd.committed]
        assert [e.index for e in out] == list(range(1, last + 1)), node_id
        assert out == [leader.log.entry(i) for i in range(1, last + 1)]


def test_only_durable_entries_are_applied():
    """Figure 2 persists the log "before responding to RPCs", and node.py
    promises committed entries are durable when handed out: a follower told
    in one AppendEntries of new entries and that they are committed applies
    them only in the Ready after the one that persists them."""
    net = Network(logs={1: [1]}, terms=1)
    new = (Entry(3, 1, data=b"a"), Entry(4, 1, data=b"b"))
    rd = net.step(1, 2, AppendEntries(term=1, leader_id=2, prev_log_index=2, prev_log_term=1,
                                      entries=new, leader_commit=4))
    assert rd.entries == list(new)
    assert [e.index for e in rd.committed] == [1, 2]  # held from before: already durable
    assert net.nodes[1].has_ready()
    assert net.process(1).committed == list(new)


def test_proposal_on_follower_is_refused_with_leader_hint():
    """§5.1: "The leader handles all client requests (if a client contacts a
    follower, the follower redirects it to the leader)." """
    net = Network()
    with pytest.raises(NotLeader) as before:
        net.nodes[2].propose(b"x")
    assert before.value.leader_hint is None  # no leader known yet
    net.elect(1)
    for follower in (2, 3):
        with pytest.raises(NotLeader) as refused:
            net.nodes[follower].propose(b"x")
        assert refused.value.leader_hint == 1
    assert net.nodes[2].log.last_index == net.nodes[1].log.last_index  # nothing appended
