"""The quiet phase: after the faults, a settled cluster on jittery links
must elect no one.

Once the healed cluster has shown it is live (a leader committed a fresh
entry and every member applied it; faults.py), the seed draws a link
delay and its jitter -- every message is late by `min_delay` to
`max_delay` ticks, uniformly, so messages overtake each other -- and a
rate of proposals, and runs `ticks` ticks with no fault at all.  Nothing
then justifies an election: a member that takes a new term, or a new
leader anywhere, is a needless election and raises `Violation`.  This is
what a failure detector must get right under jitter (rafting/raft/
detector.py); the safety checks keep running throughout.
"""

from __future__ import annotations

import random

from rafting.raft import NotLeader
from rafting.sim.checks import Violation
from rafting.sim.world import World

# (base delay, jitter) in ticks, against the simulator's 3-tick heartbeat and
# 10-tick floor: the worst leaves gaps of up to 3 + 9 ticks between heartbeats,
# more than the floor (as a 20 ms heartbeat with 20 ms of jitter would not).
DELAYS = [(0, 0), (0, 2), (1, 3), (0, 5), (2, 5), (0, 7), (0, 9), (2, 9)]


def quiet_phase(world: World, seed: int, ticks: int, rng: random.Random,
                delays: tuple[int, int] | None = None) -> tuple[int, int]:
    """Run `ticks` fault-free ticks on jittered links (`delays`: (base,
    jitter), else drawn); returns the delays (min, max) used.  Raises
    Violation on any election."""
    base, jitter = delays or rng.choice(DELAYS)
    world.min_delay, world.max_delay = base, base + jitter
    propose = rng.choice([0.0, 0.2, 0.5])
    (leader,) = world.leaders()  # the heal phase ends with one leader, applied everywhere
    members = sorted(leader.raft.config.members)
    terms = {i: world.nodes[i].raft.term for i in members}
    elections = world.checker.elections
    for tick in range(1, ticks + 1):
        world.tick()
        if rng.random() < propose:
            try:
                leader.raft.propose(f"{seed}:quiet:{tick}".encode())
            except NotLeader:
                pass  # reported below: it lost its leadership
            world.process(leader)
        moved = {i: world.nodes[i].raft.term for i in members if world.nodes[i].raft.term != terms[i]}
        if moved or world.checker.elections != elections or leader.raft.role.value != "leader":
            raise Violation(
                f"seed {seed}: needless election in the quiet phase, tick {tick} of {ticks} "
                f"(delays {world.min_delay}..{world.max_delay} ticks): terms {terms} -> {moved}, "
                f"leader {leader.id} now {leader.raft.role.value}")
    return world.min_delay, world.max_delay
