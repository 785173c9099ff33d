"""§6 / thesis §4: membership changes, one server at a time, under message loss,
with every safety check of the simulator running throughout."""

import pytest

from rafting.raft import ConfigChangeRefused, NotLeader, RaftSettings, Role
from rafting.sim.world import World

SETTINGS = RaftSettings(heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20,
                        max_entries_per_message=4, max_inflight=2, snapshot_chunk_bytes=16)


def run_until(world, done, limit=3000, propose_every=5):
    """Tick (proposing now and then, so the log grows) until `done()`."""
    for t in range(limit):
        world.tick()
        if t % propose_every == 0:
            for leader in world.leaders():
                try:
                    leader.raft.propose(f"p{world.now}".encode())
                except NotLeader:
                    pass
                world.process(leader)
        if done():
            return
    raise AssertionError(f"not done within {limit} ticks")


def leader_of(world):
    leaders = [n for n in world.leaders() if n.raft.term == max(m.raft.term for m in world.live())]
    return leaders[0] if len(leaders) == 1 else None


def change(world, make_change, goal):
    """Make one membership change on the current leader, retrying through
    leader changes and refusals, until a leader has `goal(config)` committed."""

    def attempt():
        leader = leader_of(world)
        if leader is None:
            return False
        raft = leader.raft
        if goal(raft.config):
            return raft.commit_index >= raft.log.config_index
        try:
            make_change(raft)
        except (ConfigChangeRefused, NotLeader):
            pass
        world.process(leader)
        return False

    run_until(world, attempt)


def caught_up(world, node_id):
    leader = leader_of(world)
    return leader is not None and node_id in leader.raft.progress and \
        leader.raft.progress[node_id].match >= leader.raft.commit_index


def snapshot_everywhere(world):
    for node in world.live():
        if node.sm.index > node.raft.log.snapshot_index:
            node.raft.compact(node.sm.index, node.sm.snapshot_data(world.snapshot_filler))
            world.process(node)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_grow_from_3_to_7_and_shrink_back_to_3_under_message_loss(seed):
    world = World(seed, SETTINGS, [1, 2, 3])
    world.drop, world.duplicate, world.max_delay = 0.1, 0.05, 3
    run_until(world, lambda: leader_of(world) is not None)
    for new in (4, 5, 6, 7):
        world.add_node(new)
        change(world, lambda raft: raft.add_learner(new), lambda c: new in c.learners)
        run_until(world, lambda: caught_up(world, new))
        change(world, lambda raft: raft.promote(new), lambda c: new in c.voters)
        if new == 5:
            snapshot_everywhere(world)  # later joiners start from a snapshot
    assert leader_of(world).raft.config.voters == {1, 2, 3, 4, 5, 6, 7}

    # Shrink back, taking out the current leader first.
    removed = []
    while len(removed) < 4:
        victim = leader_of(world).id if not removed else max(set(range(1, 8)) - set(removed))
        change(world, lambda raft: raft.remove(victim), lambda c: victim not in c.members)
        removed.append(victim)
    world.drop = world.duplicate = 0.0
    final = leader_of(world).raft.config.voters
    assert len(final) == 3 and not final & set(removed)
    run_until(world, lambda: len({(world.nodes[i].sm.index, world.nodes[i].sm.digest) for i in final}) == 1
              and leader_of(world) is not None, limit=500)
    assert len([n for n in world.leaders() if n.id in final]) == 1
    indexes = {world.nodes[i].sm.index for i in final}
    assert len(indexes) == 1 and indexes.pop() > 20


def test_a_removed_leader_steps_down_once_its_removal_is_committed():
    world = World(9, SETTINGS, [1, 2, 3])
    run_until(world, lambda: leader_of(world) is not None)
    old = leader_of(world).id
    change(world, lambda raft: raft.remove(old), lambda c: old not in c.members)
    run_until(world, lambda: leader_of(world) is not None and leader_of(world).id != old)
    assert world.nodes[old].raft.role is Role.FOLLOWER
    assert old not in leader_of(world).raft.config.members


def test_a_removed_node_cannot_disrupt_the_cluster():
    """A removed node hears no more heartbeats.  Whether or not it learnt of
    its removal, it must not raise anyone's term: Pre-Vote asks first, and the
    members, in touch with their leader, refuse (thesis §4.2.3)."""
    world = World(4, SETTINGS, [1, 2, 3])
    run_until(world, lambda: leader_of(world) is not None)
    leader = leader_of(world)
    victim = min(set(leader.raft.config.voters) - {leader.id})
    change(world, lambda raft: raft.remove(victim), lambda c: victim not in c.members)
    terms = {n.id: n.raft.term for n in world.live()}
    roles = set()
    for _ in range(300):
        world.tick()
        roles.add(world.nodes[victim].raft.role)
    assert {n.id: n.raft.term for n in world.live()} == terms
    assert Role.CANDIDATE not in roles and Role.LEADER not in roles
    assert leader_of(world).id == leader.id


def test_a_restarted_node_recovers_its_configuration_from_snapshot_and_log():
    world = World(5, SETTINGS, [1, 2, 3])
    run_until(world, lambda: leader_of(world) is not None)
    world.add_node(4)
    change(world, lambda raft: raft.add_learner(4), lambda c: 4 in c.learners)
    run_until(world, lambda: world.nodes[4].raft.applied_index >= 4)  # the learner has something to snapshot
    snapshot_everywhere(world)
    change(world, lambda raft: raft.promote(4), lambda c: 4 in c.voters)  # after the snapshot: in the log only
    run_until(world, lambda: all(n.raft.commit_index >= leader_of(world).raft.log.config_index for n in world.live()))
    before = {n.id: n.raft.config for n in world.live()}
    for node_id in list(before):
        world.crash(node_id)
        world.restart(node_id)
        assert world.nodes[node_id].raft.config == before[node_id]
        assert world.nodes[node_id].disk.snapshot.meta.config.voters == {1, 2, 3}
        assert world.nodes[node_id].raft.config.voters == {1, 2, 3, 4}


def test_the_snapshot_policy_asks_by_entries_and_by_bytes():
    by_entries = RaftSettings(heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20, snapshot_entries=20)
    by_bytes = RaftSettings(heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20, snapshot_log_bytes=300)
    for settings in (by_entries, by_bytes):
        world = World(3, settings, [1, 2, 3])
        run_until(world, lambda: leader_of(world) is not None)
        leader = leader_of(world)
        assert not leader.raft.snapshot_due()
        for n in range(30):
            leader.raft.propose(b"x" * 20)
        world.process(leader)
        run_until(world, lambda: leader.raft.applied_index > 30, propose_every=10**9)
        assert leader.raft.snapshot_due()
        leader.raft.compact(leader.sm.index, leader.sm.snapshot_data(0))
        world.process(leader)
        assert not leader.raft.snapshot_due()


def test_a_leader_compacts_only_once_the_followers_it_hears_hold_what_it_applied():
    """Compacting just after a commit, while every follower was a few entries
    behind, cost each an InstallSnapshot: all 195 learners of a 200-agent
    swarm at every compaction.  A leader now waits for the followers heard
    within an election timeout, and at most until twice the policy's bound."""
    settings = RaftSettings(heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20, snapshot_entries=20)
    world = World(3, settings, [1, 2, 3])
    run_until(world, lambda: leader_of(world) is not None)
    leader = leader_of(world)
    for _ in range(25):
        leader.raft.propose(b"x" * 20)
    world.process(leader)
    applied = lambda: leader.raft.applied_index  # noqa: E731
    follower = next(n for n in world.nodes.values() if n is not leader)
    run_until(world, lambda: applied() > 25 and follower.raft.applied_index > 25
              and all(pr.match >= applied() for pr in leader.raft.progress.values()), propose_every=10**9)
    assert leader.raft.snapshot_due()  # 25 entries held, every follower holds them
    assert follower.raft.snapshot_due()  # a follower's log is nobody's source: it never waits
    behind = next(iter(leader.raft.progress.values()))
    behind.match, behind.heard_at = applied() - 2, leader.raft.now
    assert not leader.raft.snapshot_due()  # heard just now, two entries short: wait for it
    behind.heard_at = leader.raft.now - settings.election_ticks_max - 1
    assert leader.raft.snapshot_due()  # silent for longer than an election timeout: not waited for
    behind.heard_at, behind.match = leader.raft.now, 0
    for _ in range(20):
        leader.raft.propose(b"x" * 20)
    world.process(leader)
    run_until(world, lambda: applied() >= 2 * settings.snapshot_entries, propose_every=10**9)
    behind.match, behind.heard_at = 0, leader.raft.now
    assert leader.raft.snapshot_due()  # twice the bound: a follower that stays behind does not keep the log
