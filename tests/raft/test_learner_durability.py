"""A learner writes its log without fsync, so what it acknowledged as a
learner may not survive a power cut.  Raft is safe with that only if none
of it is counted once the learner votes: thesis §4.2.1 adds learners ("non-
voting members") so a new server catches up before it counts; here, too,
its acknowledgements count from its promotion entry on, which it persisted
-- with its whole log -- as a voter."""

import dataclasses

from rafting.raft import AppendEntries, ClusterConfig, RaftNode
from tests.raft.harness import SETTINGS, Network

FOUR_AND_A_LEARNER = ClusterConfig(frozenset({1, 2, 3, 4}), frozenset({5}))


def _x_on_two_of_four(net: Network) -> tuple[RaftNode, int]:
    """Leader 1 proposes x while voters 3 and 4 are cut off: x reaches 1 and
    2 -- two of four voters, so it is not committed."""
    leader = net.elect(1)
    net.isolate(3)
    net.isolate(4)
    x = leader.propose(b"x")
    net.flush()
    net.deliver_all()
    assert leader.progress[2].match == x and leader.commit_index < x
    return leader, x


def test_a_learner_persists_without_sync_until_it_is_a_voter():
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    leader = net.elect(1)
    leader.propose(b"x")
    net.flush()
    net.deliver_all()
    learner_writes = [rd for rd in net.readys[5] if rd.entries]
    assert learner_writes and not any(rd.sync for rd in learner_writes)
    assert all(rd.sync for rd in net.readys[2] if rd.entries)
    leader.promote(5)
    net.flush()
    net.deliver_all()
    promoted = [rd for rd in net.readys[5] if rd.entries][len(learner_writes):]
    assert promoted and all(rd.sync for rd in promoted)  # the one carrying its promotion, and after


def test_a_learner_is_sent_committed_entries_only():
    """One AppendEntries per commit -- entries and commit index together --
    instead of an append now and a commit notice later; and a learner's
    unsynced log never holds an entry that a quorum might depend on."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    leader, x = _x_on_two_of_four(net)
    assert leader.progress[5].match < x and net.nodes[5].log.last_index < x
    net.heal()
    for _ in range(4):  # heartbeats until 3 and 4 have caught up
        net.heartbeat(1)
        net.deliver_all()
    assert leader.commit_index >= x
    assert net.nodes[5].log.last_index >= x and net.nodes[5].commit_index >= x
    to_learner = [e.msg for e in net.sent if e.dst == 5 and isinstance(e.msg, AppendEntries) and e.msg.entries]
    assert to_learner and all(m.entries[-1].index <= m.leader_commit for m in to_learner)


def test_a_promoted_learners_earlier_acknowledgements_do_not_commit():
    """Voters {1,2,3,4} (a quorum of 3), learner 5, one entry per message.
    Entry x reaches 1 and 2 only: not committed.  The leader promotes 5
    (a quorum of 3 of 5) and sends it x, then the promotion entry.  5 writes
    x still as a learner -- without fsync -- and acknowledges it; counted,
    that would make 1, 2, 5 a quorum for x at once, though 5 may lose x in a
    power cut and then vote with 3 and 4 for a leader without it.  So 5
    counts only from its promotion entry on, which it syncs with all before."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER,
                  settings=dataclasses.replace(SETTINGS, max_entries_per_message=1))
    leader, x = _x_on_two_of_four(net)
    promotion = leader.promote(5)
    net.flush()
    net.deliver(lambda e: e.dst == 5 and isinstance(e.msg, AppendEntries) and x in [m.index for m in e.msg.entries])
    net.flush()
    net.deliver(lambda e: e.src == 5)  # 5's acknowledgement of x, written unsynced
    assert 5 in leader.config.voters and leader.progress[5].match >= x
    assert leader.commit_index < x, "a learner's unsynced acknowledgement counted towards commit"
    net.deliver_all()  # 2 and 5 acknowledge the promotion entry
    assert leader.commit_index >= promotion > x


def test_a_slow_learner_is_not_sent_its_entries_again_every_heartbeat():
    """A learner starved of CPU answers late; TCP has lost nothing.  Within an
    election timeout's worth of heartbeats the leader resends it nothing, and
    when it does probe, the probe is bare: the entries follow its answer."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    leader = net.elect(1)
    net.deliver_all()
    to_learner = lambda e: e.dst == 5 and isinstance(e.msg, AppendEntries)  # noqa: E731
    others = lambda e: 5 not in (e.src, e.dst)  # noqa: E731

    def beat() -> None:  # one heartbeat period; what goes to the learner stays in flight
        net.tick(1, SETTINGS.heartbeat_ticks)
        net.deliver_all(others)

    for n in range(3):
        leader.propose(b"cmd %d" % n)
        net.flush()
        net.deliver_all(others)
        beat()
    assert leader.commit_index > net.nodes[5].log.last_index
    with_entries = lambda: [e for e in net.sent if to_learner(e) and e.msg.entries]  # noqa: E731
    sent_before = len(with_entries())
    patient = SETTINGS.election_ticks_max // SETTINGS.heartbeat_ticks
    for _ in range(patient - 2):
        beat()
    assert len(with_entries()) == sent_before, "entries sent again to a learner that is only slow"
    for _ in range(2):
        beat()  # an election timeout without progress: probe it
    last = [e.msg for e in net.sent if to_learner(e)][-1]
    assert last.entries == () and leader.progress[5].mode.value == "probe"
    net.deliver_all()  # it answers at last: the entries follow
    assert net.nodes[5].log.last_index == leader.commit_index


def test_an_idle_learner_gets_a_heartbeat_once_an_election_timeout_a_voter_every_period():
    """A learner never campaigns: a heartbeat tells it only the commit index
    (which the committed entries it is sent carry) and that the leader lives,
    so one an election timeout is enough; voters still get one every period
    (their election timers, Check-Quorum)."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    leader = net.elect(1)
    net.heartbeat(1)  # the commit notices of the leader's no-op go out
    assert leader.progress[5].mode.value == "replicate"
    net.sent.clear()
    patient = SETTINGS.election_ticks_max // SETTINGS.heartbeat_ticks
    periods = 3 * patient
    for _ in range(periods):
        net.tick(1, SETTINGS.heartbeat_ticks)
        net.deliver_all()
    beats = lambda dst: sum(1 for e in net.sent if e.src == 1 and e.dst == dst  # noqa: E731
                            and isinstance(e.msg, AppendEntries))
    assert beats(2) == periods
    assert beats(5) == periods // patient


def test_a_learner_that_loses_its_leaders_connection_does_not_campaign_early():
    """Issue 17 item 11: a learner's log said "campaigning early" when its
    leader's connection dropped, though a learner never campaigns; the core
    now says whether it will."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    net.elect(1)
    assert net.nodes[5].leader_id == 1 and net.nodes[5].leader_unreachable() is False
    assert net.nodes[2].leader_unreachable() is True
