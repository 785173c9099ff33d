"""The simulator's quiet phase (rafting/sim/quiet.py): a settled cluster on
jittered links, with no faults, must elect no one -- what the adaptive
election timeout (rafting/raft/detector.py) is for."""

import random

import pytest

from rafting.raft import RaftSettings
from rafting.sim.checks import Violation
from rafting.sim.faults import SimOptions, run_seed
from rafting.sim.quiet import DELAYS, quiet_phase
from rafting.sim.world import World

SIM = RaftSettings(heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20)


def settled(settings: RaftSettings, seed: int) -> World:
    """Five nodes on clean links, ticked until one leader's term began and
    every node applied what it committed, then a while longer."""
    world = World(seed, settings, [1, 2, 3, 4, 5])
    for _ in range(1000):
        world.tick()
        leaders = world.leaders()
        if (len(leaders) == 1 and leaders[0].raft.term_started
                and all(n.sm.index >= leaders[0].raft.commit_index for n in world.nodes.values())):
            break
    for _ in range(30):
        world.tick()
    assert len(world.leaders()) == 1
    return world


@pytest.mark.parametrize("delays", DELAYS)
@pytest.mark.parametrize("seed", range(3))
def test_jittered_links_elect_no_one_with_the_adaptive_timeout(seed, delays):
    world = settled(SIM, seed)
    elections = world.checker.elections
    assert quiet_phase(world, seed, 400, random.Random(seed), delays) == (delays[0], sum(delays))
    assert world.checker.elections == elections


def test_the_quiet_check_catches_a_timeout_too_short_for_the_jitter():
    """The check can fail: a fixed timeout of 4 to 7 ticks against
    heartbeats that arrive up to 12 ticks apart calls elections."""
    short = RaftSettings(heartbeat_ticks=3, election_ticks_min=4, election_ticks_max=8, adaptive_timeout=False)
    with pytest.raises(Violation, match="needless election in the quiet phase"):
        quiet_phase(settled(short, 1), 1, 400, random.Random(1), (0, 9))


def test_every_seed_runs_a_quiet_phase_after_healing():
    """A seed's ticks include the quiet phase, and it stays deterministic."""
    with_quiet = run_seed(7, SimOptions(fault_ticks=0, nodes=5))
    without = run_seed(7, SimOptions(fault_ticks=0, nodes=5, quiet_ticks=0))
    assert with_quiet.ticks == without.ticks + SimOptions.quiet_ticks
    assert with_quiet.elections == without.elections == 1
