"""Issue 9 item 1: a follower whose log lost entries it acknowledged.

The leader used to ignore that follower's rejections at or below the match
index it believed (the stale-rejection rule), never probed lower, and kept
it from campaigning with heartbeats: it stayed behind for good.  And a node
that lost acknowledged entries could help elect a leader lacking them."""

from rafting.raft import AppendEntries, HardState, RequestVote, RequestVoteResponse
from tests.raft.harness import Network


def _lose_tail(net: Network, node_id: int, keep_through: int, *, synced: bool) -> None:
    """Cut `node_id`'s durable log after `keep_through` and restart it; a
    loss of synced records marks the hard state as storage does."""
    storage = net.storage[node_id]
    if synced:
        storage.crash(keep=keep_through)  # the harness's log starts at index 1
    else:
        storage.truncate_from(keep_through + 1)  # gone, and nothing noticed it
    net.restart(node_id)


def test_leader_re_replicates_to_a_follower_that_lost_acknowledged_entries():
    net = Network(ids=(1, 2, 3))
    leader = net.elect(1)
    for n in range(6):
        leader.propose(f"cmd{n}".encode())
        net.flush()
        net.deliver_all()
    net.heartbeat(1)
    assert leader.progress[2].match == leader.log.last_index == 8
    _lose_tail(net, 2, keep_through=3, synced=True)
    assert net.nodes[2].log.last_index == 3
    for _ in range(3):
        net.heartbeat(1)
    # Before the fix: match stayed 8, the follower stayed at 3.
    assert net.nodes[2].log.last_index == leader.log.last_index
    assert leader.progress[2].match == leader.log.last_index
    lost = [rd.lost_tails for rd in net.readys[1] if rd.lost_tails]
    assert lost == [[(2, 8, 3)]], lost  # recorded once, for the agent's events.csv


def test_a_node_that_lost_acknowledged_entries_grants_no_vote_until_caught_up_with_a_later_leader():
    net = Network(ids=(1, 2, 3))
    leader = net.elect(1)
    leader.propose(b"x")
    net.flush()
    net.deliver_all()
    net.heartbeat(1)
    term = leader.term
    _lose_tail(net, 2, keep_through=1, synced=True)
    node = net.nodes[2]
    assert node.lost_tail_term == term
    # Caught up with the leader of its own term: still abstains (that leader
    # may hold entries beyond what it sent, see RaftNode._abstaining).
    net.heartbeat(1)
    net.heartbeat(1)
    assert node.log.last_index == leader.log.last_index
    assert node.lost_tail_term == term
    # The leader falls silent: node 2 does not campaign ...
    net.in_flight.clear()
    for _ in range(3 * net.settings.election_ticks_max):
        net.tick(2)
    assert not net.sent_of(RequestVote, src=2)
    # ... nor grant node 3, which lacks nothing, a pre-vote or a vote.
    for pre_vote in (True, False):
        node.step(3, RequestVote(term + 1, 3, 10, term, pre_vote=pre_vote))
        rd = net.process(2)
        answers = [m for _, m in rd.messages if isinstance(m, RequestVoteResponse)]
        assert answers and not answers[0].vote_granted, (pre_vote, answers)
    # A leader of a later term, once matched up to its own no-op, clears it,
    # durably.
    net.in_flight.clear()
    net.tick(1, 2 * net.settings.election_ticks_min)  # hears no one: steps down (Check-Quorum)
    net.in_flight.clear()
    net.elect(3)
    net.heartbeat(3)
    assert node.term > term and node.lost_tail_term == 0
    assert net.storage[2].hard_state.lost_tail_term == 0


def test_the_abstention_survives_a_restart():
    net = Network(ids=(1, 2, 3))
    net.elect(1)
    _lose_tail(net, 2, keep_through=1, synced=True)
    term = net.nodes[2].term
    net.restart(2)
    assert net.nodes[2].lost_tail_term == term


def test_an_unsynced_tail_lost_in_a_power_cut_is_no_reason_to_abstain():
    net = Network(ids=(1, 2, 3))
    net.elect(1)
    _lose_tail(net, 2, keep_through=1, synced=False)
    assert net.nodes[2].lost_tail_term == 0
    net.nodes[2].step(3, RequestVote(net.nodes[2].term + 1, 3, 10, 9))
    rd = net.process(2)
    assert [m.vote_granted for _, m in rd.messages if isinstance(m, RequestVoteResponse)] == [True]


def test_the_abstention_is_persisted_by_the_disk_store(tmp_path):
    from rafting.storage import DiskStorage
    from rafting.storage import hard_state as hs_file

    with DiskStorage.open(tmp_path / "raft") as store:
        store.save_hard_state(HardState(7, 2, lost_tail_term=6))
    with DiskStorage.open(tmp_path / "raft") as store:
        assert store.hard_state == HardState(7, 2, lost_tail_term=6)
    # A hard state written before the field existed reads as "lost nothing".
    old = hs_file._OLD_PAYLOAD.pack(5, 1, 3)
    assert hs_file.decode(tmp_path, memoryview(old)) == HardState(5, 3)
