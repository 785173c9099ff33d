"""§5.3: "if followers crash or run slowly, or if network packets are lost,
the leader retries AppendEntries RPCs indefinitely" -- learners too.  The
transport drops messages to learners first when a node's outgoing memory is
over its budget (rafting/net/budget.py); nothing tells the leader so.  Its
heartbeats notice: a learner that made no progress while AppendEntries were
in flight for an election timeout's worth of heartbeats is probed again from
its last acknowledged index, and a lost probe is asked again at the next
heartbeat (rafting/raft/replication.py, `_tick_leader`)."""

from rafting.raft import AppendEntries, ClusterConfig
from tests.raft.harness import SETTINGS, Network

THREE_AND_A_LEARNER = ClusterConfig(frozenset({1, 2, 3}), frozenset({4}))
PATIENCE = SETTINGS.election_ticks_max // SETTINGS.heartbeat_ticks  # heartbeats a learner is given


def _leader_with_a_learner_in_step() -> tuple[Network, object]:
    net = Network((1, 2, 3, 4), config=THREE_AND_A_LEARNER)
    leader = net.elect(1)
    for _ in range(PATIENCE + 2):  # the no-op, committed, reaches the learner
        net.heartbeat(1)
    assert net.nodes[4].log.last_index == leader.log.last_index
    return net, leader


def _commit_and_lose_it_to_the_learner(net: Network, leader) -> int:
    x = leader.propose(b"x")
    net.flush()
    net.deliver_all(lambda e: e.dst != 4)  # the voters commit x
    assert leader.commit_index >= x
    net.tick(1)  # the leader's next tick sends the learner what was committed ...
    lost = net.drop(lambda e: e.dst == 4)  # ... and the transport drops it
    assert any(isinstance(e.msg, AppendEntries) and e.msg.entries for e in lost)
    return x


def _heartbeats_until(net: Network, done, limit: int) -> int:
    for beats in range(1, limit + 1):
        net.heartbeat(1)
        if done():
            return beats
    raise AssertionError(f"not recovered after {limit} heartbeats")


def test_an_append_dropped_to_a_learner_is_recovered_by_the_leaders_probe():
    net, leader = _leader_with_a_learner_in_step()
    x = _commit_and_lose_it_to_the_learner(net, leader)
    beats = _heartbeats_until(net, lambda: net.nodes[4].log.last_index >= x, limit=2 * PATIENCE)
    assert beats <= PATIENCE + 1  # an election timeout's worth of heartbeats, then the probe
    assert net.nodes[4].commit_index >= x and leader.progress[4].match >= x


def test_a_lost_probe_to_a_learner_is_asked_again_at_the_next_heartbeat():
    net, leader = _leader_with_a_learner_in_step()
    x = _commit_and_lose_it_to_the_learner(net, leader)
    probes_lost = 0
    for _ in range(2 * PATIENCE):
        net.tick(1, SETTINGS.heartbeat_ticks)
        lost = net.drop(lambda e: e.dst == 4 and isinstance(e.msg, AppendEntries))
        net.deliver_all()
        probes_lost += sum(1 for e in lost if not e.msg.entries and e.msg.prev_log_index < x)
        if probes_lost == 2:
            break
    assert probes_lost == 2  # the probe went out, was lost, and went out again
    beats = _heartbeats_until(net, lambda: net.nodes[4].log.last_index >= x, limit=3)
    assert beats <= 2
