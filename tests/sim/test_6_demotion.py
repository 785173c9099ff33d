"""Thesis §4.1 / §4.2.1: demoting a voter to a learner is a single-server
change for quorum purposes; the demoted node keeps receiving the log (the
bounded voting set of a large swarm replaces dead voters this way)."""

from rafting.raft import ConfigChangeRefused, Role
from tests.sim.test_6_membership import SETTINGS, change, leader_of, run_until
from rafting.sim.world import World


def test_promote_then_demote_keeps_the_voting_set_and_the_demoted_node_keeps_applying():
    world = World(11, SETTINGS, [1, 2, 3])
    world.drop = 0.05
    run_until(world, lambda: leader_of(world) is not None)
    world.add_node(4)
    change(world, lambda raft: raft.add_learner(4), lambda c: 4 in c.learners)
    victim = min(leader_of(world).raft.config.voters - {leader_of(world).id})
    change(world, lambda raft: raft.promote(4), lambda c: 4 in c.voters)
    change(world, lambda raft: raft.demote(victim), lambda c: victim in c.learners)
    config = leader_of(world).raft.config
    assert config.voters == {1, 2, 3, 4} - {victim} and config.learners == {victim}
    world.drop = 0.0
    run_until(world, lambda: len({n.sm.digest for n in world.live()}) == 1
              and world.nodes[victim].sm.index == leader_of(world).raft.commit_index, limit=500)
    assert world.nodes[victim].raft.role is Role.FOLLOWER


def test_a_demoted_leader_steps_down_and_cannot_be_demoted_twice():
    world = World(12, SETTINGS, [1, 2, 3])
    run_until(world, lambda: leader_of(world) is not None)
    old = leader_of(world).id
    change(world, lambda raft: raft.demote(old), lambda c: old in c.learners)
    run_until(world, lambda: leader_of(world) is not None and leader_of(world).id != old)
    assert world.nodes[old].raft.role is Role.FOLLOWER
    leader = leader_of(world).raft
    try:
        leader.demote(old)
    except ConfigChangeRefused as exc:
        assert "not a voter" in str(exc)
    else:
        raise AssertionError("demoting a learner must be refused")
