"""A learner writes its log without fsync, so what it acknowledged as a
learner may not survive a power cut.  Raft is safe with that only if none
of it is counted once the learner votes: thesis §4.2.1 adds learners ("non-
voting members") so a new server catches up before it counts; here, too,
its acknowledgements count from its promotion entry on, which it persisted
-- with its whole log -- as a voter."""

from rafting.raft import ClusterConfig
from tests.raft.harness import Network

FOUR_AND_A_LEARNER = ClusterConfig(frozenset({1, 2, 3, 4}), frozenset({5}))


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


def test_a_promoted_learners_earlier_acknowledgements_do_not_commit():
    """Voters {1,2,3,4} (a quorum of 3), learner 5.  Entry x reaches 1, 2
    and 5 only: not committed.  Once 5 is promoted (a quorum of 3 of 5), its
    learner-era acknowledgement of x would make 1, 2, 5 a quorum at once --
    but 5 may lose x in a power cut and then vote with 3 and 4 for a leader
    without it.  So x waits until 5 acknowledged its promotion."""
    net = Network((1, 2, 3, 4, 5), config=FOUR_AND_A_LEARNER)
    leader = net.elect(1)
    net.isolate(3)
    net.isolate(4)
    x = leader.propose(b"x")
    net.flush()
    net.deliver_all()
    assert leader.progress[2].match == leader.progress[5].match == x
    assert leader.commit_index < x
    promotion = leader.promote(5)
    net.flush()  # the leader has persisted the promotion; nothing delivered yet
    assert 5 in leader.config.voters
    assert leader.commit_index < x, "a learner's unsynced acknowledgement counted towards commit"
    net.deliver_all()  # 2 and 5 acknowledge the promotion entry
    assert leader.commit_index >= promotion > x
