"""Seeded fault schedules, in the supervisor's vocabulary.

`run_seed(seed)` draws a cluster size and fault rates from the seed, runs a
fault phase in which every tick may bring a `kill`, `restart`, `pause`,
`resume`, `kill` of the leader, `partition` (symmetric, one-way, or the leader isolated), `heal`,
lossy or slow links (`drop`, `delay`, duplicates), proposals, leadership
transfers, snapshots and membership changes, then heals everything and
demands liveness: a leader committing a fresh proposal within a bounded
number of ticks, and every member of the final configuration applying it
within a further bound proportional to how far behind the slowest one is;
then a quiet phase on jittered links with no faults, in which no election
may happen (quiet.py).  Any violated
property raises `Violation` naming the seed, which replays exactly.
"""

from __future__ import annotations

import heapq
import os
import random
import tempfile
from pathlib import Path
from dataclasses import dataclass, field

from rafting.raft import AppendEntriesResponse, ClusterConfig, ConfigChangeRefused, NotLeader, RaftSettings, Role
from rafting.sim.canaries import storage_canary
from rafting.sim.checks import Violation
from rafting.sim.quiet import quiet_phase
from rafting.sim.world import World

MAX_NODES = 7


@dataclass
class SimOptions:
    fault_ticks: int = 400
    heal_ticks: int = 400
    snapshots: bool = True
    membership: bool = True
    canaries: frozenset[str] = frozenset()
    nodes: int | None = None  # None: drawn from the seed (1 to 7)
    amnesia: bool = True
    real_disk_every: int = 10  # every tenth seed keeps its logs in the real DiskStorage (0: never)
    quiet_ticks: int = 200  # then a fault-free phase on jittered links that must elect no one (quiet.py)
    adaptive_timeout: bool = True  # False: the fixed election timeout, for comparison


@dataclass
class SimResult:
    seed: int
    nodes: int
    ticks: int
    elections: int
    committed: int
    faults: dict[str, int] = field(default_factory=dict)


def run_seed(seed: int, options: SimOptions = SimOptions()) -> SimResult:
    real_disk = options.real_disk_every and seed % options.real_disk_every == 3
    if real_disk or storage_canary(options.canaries):
        # In memory where the system has it: the simulated crash decides what is lost.
        shm = "/dev/shm" if os.access("/dev/shm", os.W_OK) else None
        with tempfile.TemporaryDirectory(prefix=f"rafting-sim-{seed}-", dir=shm) as root:
            return _run_seed(seed, options, Path(root))
    return _run_seed(seed, options, None)


def _run_seed(seed: int, options: SimOptions, disk_root: Path | None) -> SimResult:
    n = options.nodes or random.Random(f"nodes:{seed}").choice([1, 2, 3, 3, 3, 4, 5, 5, 5, 6, 7])
    world = World(seed, _settings(seed, options.adaptive_timeout), list(range(1, n + 1)), canaries=options.canaries, disk_root=disk_root)
    try:
        return _drive(world, seed, n, options)
    finally:
        world.close()


def _drive(world: World, seed: int, n: int, options: SimOptions) -> SimResult:
    rng = world.rng
    rates = {
        "kill": rng.choice([0.0, 0.005, 0.01, 0.02]),
        "kill_leader": rng.choice([0.0, 0.005, 0.01, 0.03]),
        "restart": rng.choice([0.02, 0.05]),
        "pause": rng.choice([0.0, 0.005, 0.01]),
        "partition": rng.choice([0.0, 0.005, 0.01, 0.02]),
        "propose": rng.choice([0.1, 0.3, 0.6]),
        "transfer": rng.choice([0.0, 0.005, 0.01]),
        "snapshot": rng.choice([0.0, 0.01, 0.03]) if options.snapshots else 0.0,
        "member": rng.choice([0.0, 0.01, 0.03]) if options.membership else 0.0,
        "crash_mid_persist": rng.choice([0.0, 0.001, 0.005]),
        # A chaos script's favourite: kill the leader right after it proposed,
        # while its AppendEntries are still on the wire (Figure 8's recipe).
        "kill_after_propose": rng.choice([0.0, 0.0, 0.02, 0.1]),
        # Figure 8's other half: the leader's last words reach one follower only.
        "partial_then_kill": rng.choice([0.0, 0.0, 0.0, 0.01, 0.03]),
        # ... and a new leader that dies before its no-op is anywhere.
        "kill_new_leader": rng.choice([0.0, 0.0, 0.2, 0.5]),
        # A crash that also loses records the node had synced (issue 9 item 1),
        # on a minority at most: it abstains from elections until caught up.
        "amnesia": rng.choice([0.0, 0.0, 0.01, 0.03]) if options.amnesia else 0.0,
        # ... struck while its last acknowledgement is on the wire (issue 16 item 2).
        "amnesia_in_flight": rng.choice([0.0, 0.01, 0.02, 0.05]) if options.amnesia else 0.0,
    }
    world.drop = rng.choice([0.0, 0.0, 0.05, 0.15, 0.3])
    world.duplicate = rng.choice([0.0, 0.05, 0.2])
    world.max_delay = rng.choice([0, 1, 2, 4, 8])
    world.batching = rng.choice([0.0, 0.5, 0.9])
    world.crash_after_truncation = rng.choice([0.0, 0.1, 0.3])
    counts: dict[str, int] = {}
    doomed: set[int] = set()  # terms whose leader had its chance
    proposals = 0

    def did(what: str) -> None:
        counts[what] = counts.get(what, 0) + 1

    for _ in range(options.fault_ticks):
        world.tick(rates["crash_mid_persist"])
        ids = sorted(world.nodes)
        live = [n.id for n in world.nodes.values() if n.alive]
        dead = [i for i in ids if i not in live]
        if live and rng.random() < rates["kill"]:
            world.crash(rng.choice(live)); did("kill")
        leaders = world.leaders()
        if leaders and rng.random() < rates["kill_leader"]:
            victim = rng.choice(leaders).id
            world.crash(victim); did("kill")
            # Its sockets close at once: the followers that see it may campaign early.
            for node in world.live():
                if node.raft.leader_id == victim and rng.random() < 0.8:
                    node.raft.leader_unreachable()
                    world.process(node)
        if live and rng.random() < rates["amnesia"]:
            victim = rng.choice(live)
            if _abstainers_stay_a_minority(world, {victim}):
                world.crash(victim, amnesia=True); did("amnesia")
                if rng.random() < 0.5:
                    # Restarted at once (a supervisor's restart): its last
                    # acknowledgements may still be on the wire when it
                    # catches up -- the race lost_tail.py's rule (a) is for.
                    world.restart(victim)
        if rng.random() < rates["amnesia_in_flight"] and _amnesia_in_flight(world, rng):
            did("amnesia")
        if dead and rng.random() < rates["restart"]:
            world.restart(rng.choice(dead)); did("restart")
        if live and rng.random() < rates["pause"]:
            victim = rng.choice(live)
            if world.nodes[victim].paused:
                world.resume(victim); did("resume")
            else:
                world.pause(victim); did("pause")
        if rng.random() < rates["partition"]:
            _partition(world, rng); did("partition")
        if world.blocked and rng.random() < 0.02:
            world.heal(); did("heal")
        if rng.random() < rates["propose"]:
            proposals += 1
            proposer = _propose(world, rng, f"{seed}:{proposals}".encode())
            if proposer is not None and rng.random() < rates["kill_after_propose"]:
                world.crash(proposer.id); did("kill")
        if rng.random() < rates["partial_then_kill"]:
            _partial_then_kill(world, rng, f"{seed}:{proposals}:last".encode()); did("kill")
        for leader in world.leaders():
            term = leader.raft.term
            if term not in doomed and rng.random() < rates["kill_new_leader"]:
                _cut_off(world, rng, leader)
                world.crash(leader.id); did("kill")
            doomed.add(term)
        if rng.random() < rates["transfer"]:
            _transfer(world, rng); did("transfer")
        if rng.random() < rates["snapshot"]:
            _snapshot(world, rng); did("snapshot")
        if rng.random() < rates["member"]:
            did(_change_membership(world, rng))

    # Heal everything, then demand progress.
    world.heal()
    world.drop = world.duplicate = world.crash_after_truncation = 0.0
    world.max_delay = min(world.max_delay, 2)
    for node in list(world.nodes.values()):
        if not node.alive:
            world.restart(node.id)
        elif node.paused:
            world.resume(node.id)
    marker = f"{seed}:healed".encode()
    marker_index = None
    deadline, tick, caught_up_bound = options.heal_ticks, 0, None
    while not (marker_index is not None and _applied_everywhere(world, marker_index, marker)):
        if tick >= deadline:
            state = {i: (n.raft.role.value, n.raft.term, n.raft.commit_index, sorted(n.raft.config.voters))
                     for i, n in world.nodes.items() if n.alive}
            what = ("no new entry committed" if caught_up_bound is None
                    else f"the new entry not applied on every member ({caught_up_bound} ticks allowed to catch up)")
            raise Violation(f"seed {seed}: liveness: {what} within {tick} ticks of healing; nodes {state}")
        world.tick()
        tick += 1
        if not _leader_holds(world, marker_index, marker):
            marker_index = _propose_marker(world, marker)  # none yet, or it was lost
        elif caught_up_bound is None and _committed(world, marker_index):
            # Committed within the bound; now every member must catch up, in
            # time proportional to how far behind the slowest one is (with a
            # window of one entry, a round trip per entry).
            caught_up_bound = 20 + 8 * _lag(world)
            deadline = max(deadline, tick + caught_up_bound)
    if options.quiet_ticks:
        quiet_phase(world, seed, options.quiet_ticks, rng)
    return SimResult(seed, n, world.now, world.checker.elections, world.checker.max_commit, counts)


def _settings(seed: int, adaptive: bool) -> RaftSettings:
    # Small batches and chunks make the interesting interleavings common.
    return RaftSettings(
        heartbeat_ticks=3, election_ticks_min=10, election_ticks_max=20, adaptive_timeout=adaptive,
        max_entries_per_message=(1, 1, 2, 4)[seed % 4], max_inflight=1 + seed % 3, snapshot_chunk_bytes=16,
    )


def _propose_marker(world: World, marker: bytes) -> int | None:
    for leader in world.leaders():
        try:
            index = leader.raft.propose(marker)
        except NotLeader:
            continue
        world.process(leader)
        return index
    return None


def _committed(world: World, index: int) -> bool:
    return any(leader.raft.commit_index >= index for leader in world.leaders())


def _lag(world: World) -> int:
    leader = world.leaders()[0]
    members = [world.nodes[i] for i in leader.raft.config.members if i in world.nodes]
    return max(0, leader.raft.commit_index - min((m.sm.index for m in members if m.alive), default=0))


def _leader_holds(world: World, index: int | None, marker: bytes) -> bool:
    for leader in world.leaders():
        log = leader.raft.log
        if index is not None and log.snapshot_index < index <= log.last_index and log.entry(index).data == marker:
            return True
    return False


def _applied_everywhere(world: World, index: int, marker: bytes) -> bool:
    """Has every member of the leader's configuration applied the marker?"""
    leaders = world.leaders()
    if len(leaders) != 1 or world.checker.applied_at.get(index, (0, b""))[1] != marker:
        return False
    for node_id in leaders[0].raft.config.members:
        node = world.nodes.get(node_id)
        if node is None or not node.alive or node.sm.index < index:
            return False
    return True


def _abstainers_stay_a_minority(world: World, more: set[int] = frozenset(), config=None) -> bool:
    """Would the nodes that abstain (having lost acknowledged entries), with
    `more`, stay a minority of the voters of every configuration in play?
    Past that, no election can succeed until one catches up -- which needs an
    election: a limit of the rule, not a bug the simulator should report."""
    abstain = {i for i, n in world.nodes.items() if n.abstaining} | set(more)
    configs = [world.checker.config_at(world.checker.max_commit)]
    configs += [c for c in (n.config() for n in world.nodes.values()) if c is not None]
    if config is not None:
        configs.append(config)
    return all(2 * len(abstain & c.voters) < len(c.voters) for c in configs if c.voters)


def _amnesia_in_flight(world: World, rng) -> bool:
    """A follower's acknowledgement is on the wire when it loses (amnesia)
    the records it acknowledged; it restarts at once, and the
    acknowledgement arrives only after it has heard from the leader again.
    The leader may then commit an entry counting it that the follower no
    longer holds: a rule that ended its abstention on what it heard first
    (the leader's commit index) would let it vote without that entry."""
    for pos, (due, seq, src, dst, msg) in enumerate(world.queue):
        node = world.nodes.get(src)
        if (isinstance(msg, AppendEntriesResponse) and msg.success and node is not None and node.alive
                and _abstainers_stay_a_minority(world, {src})):
            world.crash(src, amnesia=True)
            world.restart(src)
            world.queue[pos] = (due + rng.randint(3, 30), seq, src, dst, msg)
            heapq.heapify(world.queue)
            return True
    return False


def _partition(world: World, rng) -> None:
    ids = sorted(world.nodes)
    kind = rng.choice(["split", "one-way", "isolate-leader"])
    if kind == "split" and len(ids) > 1:
        world.partition(set(rng.sample(ids, rng.randint(1, len(ids) - 1))))
    elif kind == "one-way" and len(ids) > 1:
        a, b = rng.sample(ids, 2)
        world.cut_one_way(a, b)
    else:
        for leader in world.leaders():
            world.partition({leader.id})


def _propose(world: World, rng, data: bytes):
    """Propose on a random node, or on the leader it names; returns the node
    that took the proposal, if any."""
    live = world.live()
    if not live:
        return None
    node = rng.choice(live)
    try:
        node.raft.propose(data)
    except NotLeader as refused:
        target = world.nodes.get(refused.leader_hint)
        if target is not None and target.alive and not target.paused:
            try:
                target.raft.propose(data)
            except NotLeader:
                return None
            node = target
        else:
            return None
    world.process(node)
    return node


def _partial_then_kill(world: World, rng, data: bytes) -> None:
    """The leader proposes, its messages reach one follower only, and it dies."""
    for leader in world.leaders():
        try:
            for n in range(rng.randint(1, 3)):
                leader.raft.propose(data + bytes([n]))
        except NotLeader:
            return
        world.process(leader)
        _cut_off(world, rng, leader)
        world.crash(leader.id)
        return


def _cut_off(world: World, rng, leader) -> None:
    """Lose what `leader` has on the wire, but to one follower at most."""
    others = sorted(leader.raft.config.members - {leader.id})
    keep = rng.choice(others + [None])
    world.queue = [m for m in world.queue if m[2] != leader.id or m[3] == keep]
    heapq.heapify(world.queue)


def _transfer(world: World, rng) -> None:
    for leader in world.leaders():
        voters = sorted(leader.raft.config.voters - {leader.id})
        if voters:
            leader.raft.transfer_leadership(rng.choice(voters))
            world.process(leader)


def _snapshot(world: World, rng) -> None:
    live = [n for n in world.live() if n.raft.applied_index > n.raft.log.snapshot_index]
    if live:
        node = rng.choice(live)
        # The state machine can only describe itself as of what it applied.
        node.raft.compact(node.sm.index, node.sm.snapshot_data(world.snapshot_filler))
        world.process(node)


def _change_membership(world: World, rng) -> str:
    leaders = world.leaders()
    if not leaders:
        return "member-none"
    leader = leaders[0]
    config = leader.raft.config
    absent = [i for i in range(1, MAX_NODES + 1) if i not in config.members]
    choice = rng.choice(["add", "promote", "remove"])
    try:
        if choice == "add" and absent:
            new = rng.choice(absent)
            world.add_node(new)
            leader.raft.add_learner(new)
        elif choice == "promote" and config.learners:
            target = rng.choice(sorted(config.learners))
            if not _abstainers_stay_a_minority(world, config=ClusterConfig(config.voters | {target})):
                return "member-skip"
            leader.raft.promote(target)
        elif choice == "remove" and len(config.members) > 1:
            target = rng.choice(sorted(config.members))
            if not _abstainers_stay_a_minority(world, config=ClusterConfig(config.voters - {target})):
                return "member-skip"
            leader.raft.remove(target)
        else:
            return "member-skip"
    except (ConfigChangeRefused, NotLeader):
        return "member-refused"
    world.process(leader)
    return f"member-{choice}"
