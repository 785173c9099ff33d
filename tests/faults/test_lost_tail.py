"""Issue 9 item 1: a follower whose log lost entries it acknowledged.

The leader used to ignore that follower's rejections at or below the match
index it believed (the stale-rejection rule), never probed lower, and kept
it from campaigning with heartbeats: it stayed behind for good.  And a node
that lost acknowledged entries could help elect a leader lacking them."""

import struct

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


def _abstainer(net: Network) -> tuple[int, int]:
    """Node 2 lost its synced log after entry 1 (it had synced through the
    leader's last entry, S); returns (term, S)."""
    leader = net.elect(1)
    leader.propose(b"x")
    net.flush()
    net.deliver_all()
    net.heartbeat(1)
    term, last = leader.term, leader.log.last_index
    _lose_tail(net, 2, keep_through=1, synced=True)
    node = net.nodes[2]
    assert (node.lost_tail_term, node.lost_tail_index, node.lost_tail_last_term) == (term, last, term)
    return term, last


def test_a_node_that_lost_acknowledged_entries_neither_campaigns_nor_votes_for_a_log_behind_the_one_it_lost():
    net = Network(ids=(1, 2, 3))
    term, last = _abstainer(net)
    node = net.nodes[2]
    net.in_flight.clear()
    for _ in range(3 * net.settings.election_ticks_max):
        net.tick(2)
    assert not net.sent_of(RequestVote, src=2)
    # Node 3's log ends one entry short of what node 2 had synced: no vote,
    # no pre-vote -- node 3 may lack an entry node 2 helped commit.
    for pre_vote in (True, False):
        node.step(3, RequestVote(term + 1, 3, last - 1, term, pre_vote=pre_vote))
        rd = net.process(2)
        answers = [m for _, m in rd.messages if isinstance(m, RequestVoteResponse)]
        assert answers and not answers[0].vote_granted, (pre_vote, answers)


def test_an_abstainer_votes_for_a_candidate_that_holds_the_log_it_lost():
    """Issue 16 item 2: abstainers used to refuse every vote, so a majority
    of them could never elect anyone; a candidate at least as up to date as
    the log they lost holds every entry they may have acknowledged."""
    net = Network(ids=(1, 2, 3))
    term, last = _abstainer(net)
    node = net.nodes[2]
    for pre_vote in (True, False):
        node.step(3, RequestVote(term + 1, 3, last, term, pre_vote=pre_vote))
        rd = net.process(2)
        answers = [m for _, m in rd.messages if isinstance(m, RequestVoteResponse)]
        assert answers and answers[0].vote_granted, (pre_vote, answers)
    assert node.lost_tail_term == term  # a vote ends nothing: it still lacks the entries


def test_a_majority_of_abstainers_elects_the_node_that_holds_what_they_lost():
    net = Network(ids=(1, 2, 3))
    leader = net.elect(1)
    leader.propose(b"x")
    net.flush()
    net.deliver_all()
    net.heartbeat(1)
    old_term = leader.term
    _lose_tail(net, 2, keep_through=1, synced=True)
    _lose_tail(net, 3, keep_through=1, synced=True)
    assert net.nodes[2].lost_tail_term and net.nodes[3].lost_tail_term
    net.in_flight.clear()
    net.tick(1, 2 * net.settings.election_ticks_min)  # hears no one: steps down (Check-Quorum)
    net.in_flight.clear()
    # Before the fix abstainers refused every vote: node 1 could never win.
    assert net.elect(1, replicate=False).term > old_term
    assert net.nodes[2].lost_tail_term and net.nodes[3].lost_tail_term  # elected by abstainers
    net.deliver_all()
    net.heartbeat(1)
    assert net.nodes[2].lost_tail_term == net.nodes[3].lost_tail_term == 0


def test_an_abstainer_caught_up_with_the_leader_of_its_own_term_through_its_lost_log_stops_abstaining():
    """Issue 16 item 2: abstention used to end only under a leader of a
    later term, so a node caught up with the current leader abstained for
    as long as that leader lived."""
    net = Network(ids=(1, 2, 3))
    term, last = _abstainer(net)
    node = net.nodes[2]
    net.heartbeat(1)
    net.heartbeat(1)
    assert node.term == term and node.log.last_index >= last
    assert node.lost_tail_term == 0
    assert net.storage[2].hard_state.lost_tail_term == 0  # durably


def test_an_abstainer_matched_only_below_its_lost_log_keeps_abstaining():
    net = Network(ids=(1, 2, 3))
    term, last = _abstainer(net)
    node = net.nodes[2]
    # The leader's entries through last - 1 only: not yet what it had synced.
    leader = net.nodes[1]
    node.step(1, AppendEntries(term, 1, 1, leader.log.term_at(1), leader.log.slice(2, last), leader.commit_index))
    net.process(2)
    assert node.log.last_index == last - 1 and node.lost_tail_term == term


def test_the_operator_may_end_an_abstention_by_hand():
    net = Network(ids=(1, 2, 3))
    term, _ = _abstainer(net)
    node = net.nodes[2]
    assert node.forget_lost_tail() is True
    net.process(2)
    assert node.lost_tail_term == 0 and net.storage[2].hard_state.lost_tail_term == 0
    assert node.forget_lost_tail() is False  # nothing to forget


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
    with DiskStorage.open(tmp_path / "raft") as store:
        store.save_hard_state(HardState(7, 2, 6, lost_tail_index=40, lost_tail_last_term=5))
    with DiskStorage.open(tmp_path / "raft") as store:
        assert store.hard_state == HardState(7, 2, 6, 40, 5)
    # A hard state written before a field existed reads it as 0: "lost
    # nothing", or a loss whose reach is unknown.
    assert hs_file.decode(tmp_path, memoryview(struct.pack("<QBq", 5, 1, 3))) == HardState(5, 3)
    assert hs_file.decode(tmp_path, memoryview(struct.pack("<QBqQ", 5, 1, 3, 4))) == HardState(5, 3, 4)
