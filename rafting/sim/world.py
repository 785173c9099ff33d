"""The simulated world: nodes, their disks, and the network between them.

Everything is driven by one `random.Random(seed)`, so a run replays exactly.
Time is the tick; every live, unpaused node is ticked once per tick.  The
network holds messages in a heap keyed by delivery tick, so random delays
reorder them; it can drop, duplicate and cut links one way or both.  A
node's disk is a MemoryStorage (rafting/storage/memory.py), which keeps what
a real one keeps: the hard state and snapshot are durable once saved,
appended entries only once synced, so a crash in the middle of persisting a
Ready may lose an unsynced suffix; it refuses what DiskStorage refuses.
With `disk_root`, nodes use the real DiskStorage instead
(rafting/sim/real_disk.py).  Several messages may be stepped before a Ready is
taken, as the agent does with what one read brought.

Readys are carried out by the agent's own driver (rafting/driver.py), with
`apply_first`: the committed entries are applied before the Ready is
persisted (the contract allows it, since they must already be durable --
and the checker checks they are), then a leader's early messages are sent,
the Ready persisted (a crash may strike after the writes, before the sync),
the rest sent, and the core advanced.  The checker watches through the
driver's Storage, Transport and StateMachine (`_CheckedDisk`, `_Link`,
`_CheckedMachine`).
"""

from __future__ import annotations

import hashlib
import heapq
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any
from pathlib import Path

from rafting.driver import ReadyDriver
from rafting.raft import ClusterConfig, Entry, HardState, Message, RaftNode, RaftSettings, Ready, Snapshot
from rafting.storage.memory import MemoryStorage
from rafting.storage.persist import persist_ready
from rafting.sim.canaries import node_class, storage_canary
from rafting.sim.checks import Checker
from rafting.sim.real_disk import RealDisk


def _crash_disk(disk: MemoryStorage | RealDisk, rng: random.Random) -> None:
    """Lose some of what was appended but not synced."""
    if isinstance(disk, RealDisk):
        disk.crash(rng)
        return
    disk.crash(keep=rng.randint(disk.synced, len(disk.entries)))


def _lose_synced_tail(disk: MemoryStorage | RealDisk, rng: random.Random) -> bool:
    """Amnesia: damage to records that were synced -- bit rot, a bad
    sector -- which recovery repairs by cutting the log there, marking the
    hard state: this node may have acknowledged what it lost
    (rafting/raft/node.py, `_abstaining`)."""
    if isinstance(disk, RealDisk):
        return disk.lose_synced_tail(rng)
    if not disk.synced:
        return False
    disk.crash(keep=rng.randint(max(0, disk.synced - 8), disk.synced - 1))
    return True


class _Crash(Exception):
    """A crash struck in the middle of persisting a Ready."""


class StateMachine:
    """The application: a running digest of every applied entry, so two
    nodes agree on their state exactly when they applied the same entries."""

    def __init__(self, snapshot: Snapshot | None = None) -> None:
        self.index = 0
        self.digest = b""
        if snapshot is not None:
            self.restore(snapshot)

    def apply(self, entry: Entry) -> None:
        assert entry.index == self.index + 1, f"applied {entry.index} after {self.index}"
        self.index = entry.index
        self.digest = hashlib.blake2b(self.digest + entry.data, digest_size=8).digest()

    def snapshot_data(self, filler: int) -> bytes:
        # Filler makes snapshots span several InstallSnapshot chunks.
        return self.index.to_bytes(8, "big") + self.digest + bytes(filler)

    def restore(self, snapshot: Snapshot) -> None:
        self.index = int.from_bytes(snapshot.data[:8], "big")
        self.digest = snapshot.data[8:16]
        assert self.index == snapshot.meta.last_included_index


@dataclass
class SimNode:
    id: int
    disk: MemoryStorage | RealDisk = field(default_factory=MemoryStorage)
    raft: RaftNode | None = None
    sm: StateMachine | None = None
    driver: ReadyDriver | None = None
    writes: _CheckedDisk | None = None  # the driver's Storage: the disk, checked
    paused: bool = False
    held: list = field(default_factory=list)  # messages that arrived while paused
    incarnation: int = 0

    @property
    def alive(self) -> bool:
        return self.raft is not None

    @property
    def abstaining(self) -> bool:
        """Lost acknowledged entries and has not caught up since."""
        return bool(self.lost_tail[0])

    @property
    def lost_tail(self) -> tuple[int, int, int]:
        """(lost_tail_term, lost_tail_index, lost_tail_last_term), as the
        node holds them, or as its disk does while it is down."""
        s = self.raft if self.raft is not None else self.disk.hard_state
        return s.lost_tail_term, s.lost_tail_index, s.lost_tail_last_term

    def config(self) -> ClusterConfig | None:
        return self.raft.log.config if self.raft is not None else getattr(self, "last_config", None)


class World:
    def __init__(self, seed: int, settings: RaftSettings, founders: list[int], *,
                 canaries: frozenset[str] = frozenset(), snapshot_filler: int = 40,
                 disk_root: Path | None = None) -> None:
        self.seed = seed
        self.rng = random.Random(seed)
        self.settings = settings
        self.canaries = canaries
        self.bootstrap = ClusterConfig(frozenset(founders))
        self.now = 0
        self.nodes: dict[int, SimNode] = {}
        self.queue: list = []
        self._seq = 0
        self.drop = 0.0
        self.duplicate = 0.0
        self.min_delay = 0  # a message is delivered min_delay..max_delay ticks after it is sent
        self.max_delay = 1
        self.crash_after_truncation = 0.0  # the chance a truncated log crashes before its sync
        self.blocked: set[tuple[int, int]] = set()  # (from, to) links that lose everything
        # How often a node steps the next due message before taking a Ready,
        # as the agent steps everything one read brought (issue 9 item 2).
        self.batching = 0.0
        self.snapshot_filler = snapshot_filler
        self.disk_root = disk_root  # set: nodes keep their log in a real DiskStorage under it
        self.checker = Checker(self)
        for node_id in founders:
            self.add_node(node_id, self.bootstrap)

    # --- nodes --------------------------------------------------------------

    def add_node(self, node_id: int, initial_config: ClusterConfig | None = None) -> SimNode:
        node = self.nodes.get(node_id)
        if node is None:
            disk = (RealDisk(self.disk_root / str(node_id), storage_canary(self.canaries))
                    if self.disk_root is not None else MemoryStorage())
            node = self.nodes[node_id] = SimNode(node_id, disk)
            node.initial_config = initial_config or ClusterConfig(frozenset())
        if not node.alive:
            self._boot(node)
        return node

    def _boot(self, node: SimNode) -> None:
        node.incarnation += 1
        node.disk.reopen()  # the real DiskStorage recovers its directory; MemoryStorage is what survived
        rng = random.Random(self.rng.getrandbits(64))
        node.raft = node_class(self.canaries)(
            node.id, self.settings, rng, initial_config=node.initial_config,
            hard_state=node.disk.hard_state, snapshot=node.disk.snapshot,
            entries=list(node.disk.entries),
        )
        node.sm = StateMachine(node.disk.snapshot)
        node.writes = _CheckedDisk(self, node)
        node.driver = ReadyDriver(node.raft, node.writes, _Link(self, node), _CheckedMachine(self, node),
                                  apply_first=True)
        node.paused = False
        node.held = []
        self.checker.booted(node)
        self.process(node)

    def crash(self, node_id: int, amnesia: bool = False) -> None:
        """Kill the node; with `amnesia` it also loses records it had synced."""
        node = self.nodes[node_id]
        if node.alive:
            node.last_config = node.raft.log.config  # approximately what it would recover
            node.raft = node.sm = node.driver = None
            _crash_disk(node.disk, self.rng)
            if amnesia:
                _lose_synced_tail(node.disk, self.rng)
            node.held = []
            node.paused = False

    def restart(self, node_id: int) -> None:
        node = self.nodes[node_id]
        if not node.alive:
            self._boot(node)

    def pause(self, node_id: int) -> None:
        if self.nodes[node_id].alive:
            self.nodes[node_id].paused = True

    def resume(self, node_id: int) -> None:
        node = self.nodes[node_id]
        if node.alive and node.paused:
            node.paused = False
            held, node.held = node.held, []
            for sender, msg in held:
                if not node.alive:
                    break  # it crashed handling what it held
                node.raft.step(sender, msg)
                self.process(node)

    def close(self) -> None:
        for node in self.nodes.values():
            if isinstance(node.disk, RealDisk) and node.disk._view is None:
                node.disk.store.close()

    def live(self) -> list[SimNode]:
        return [n for n in self.nodes.values() if n.alive and not n.paused]

    def leaders(self) -> list[SimNode]:
        return [n for n in self.live() if n.raft.role.value == "leader"]

    # --- the driver ---------------------------------------------------------

    def process(self, node: SimNode, crash_mid_persist: float = 0.0) -> None:
        """Drain the node's Ready queue through its driver; with
        `crash_mid_persist`, each Ready may crash the node after its writes,
        before their sync."""
        raft, driver = node.raft, node.driver
        if raft is None or driver is None:
            return
        node.writes.crash_chance = crash_mid_persist
        while raft.has_ready():
            try:
                driver.handle(raft.ready())
            except _Crash:
                self.crash(node.id)
                return
            self.checker.after_step(node)

    def send(self, src: int, dst: int, msg) -> None:
        rng = self.rng
        if rng.random() < self.drop:
            return
        copies = 2 if rng.random() < self.duplicate else 1
        for _ in range(copies):
            self._seq += 1
            heapq.heappush(self.queue, (self.now + rng.randint(self.min_delay, self.max_delay), self._seq, src, dst, msg))

    def deliver_due(self, crash_mid_persist: float = 0.0) -> None:
        pending: dict[int, SimNode] = {}  # stepped, Ready not yet taken
        while self.queue and self.queue[0][0] <= self.now:
            _, _, src, dst, msg = heapq.heappop(self.queue)
            node = self.nodes.get(dst)
            if node is None or not node.alive or (src, dst) in self.blocked:
                continue
            if node.paused:
                node.held.append((src, msg))
                continue
            node.raft.step(src, msg)
            if self.batching and self.rng.random() < self.batching:
                pending[node.id] = node
                continue
            pending.pop(node.id, None)
            self.process(node, crash_mid_persist)
        for node in pending.values():
            self.process(node, crash_mid_persist)

    def tick(self, crash_mid_persist: float = 0.0) -> None:
        self.now += 1
        self.deliver_due(crash_mid_persist)
        for node in self.live():
            node.raft.tick()
            self.process(node, crash_mid_persist)

    # --- partitions ---------------------------------------------------------

    def partition(self, group: set[int]) -> None:
        """Cut every link between `group` and the rest, both ways."""
        others = set(self.nodes) - group
        for a in group:
            for b in others:
                self.blocked |= {(a, b), (b, a)}

    def cut_one_way(self, src: int, dst: int) -> None:
        self.blocked.add((src, dst))

    def heal(self) -> None:
        self.blocked.clear()


class _CheckedDisk:
    """The driver's Storage: the node's disk, with the checker looking at
    each write before it lands, and a crash that may strike once the writes
    are made, before their sync."""

    def __init__(self, world: World, node: SimNode) -> None:
        self.world, self.node = world, node
        self.crash_chance = 0.0

    def __getattr__(self, name: str) -> Any:  # reading: the disk's own
        return getattr(self.node.disk, name)

    def save_snapshot(self, snap: Snapshot) -> None:
        self.world.checker.saving_snapshot(self.node, snap)
        self.node.disk.save_snapshot(snap)

    def truncate_from(self, index: int) -> None:
        self.node.disk.truncate_from(index)
        self._truncated = True

    def append(self, entries: Sequence[Entry]) -> None:
        self.world.checker.appending(self.node, entries)
        self.node.disk.append(entries)

    def save_hard_state(self, hs: HardState) -> None:
        self.world.checker.saving_hard_state(self.node, hs)
        self.node.disk.save_hard_state(hs)

    def sync(self) -> None:
        # A crash may strike once the writes are made, before their sync --
        # more often right after a truncation, the window where a store's
        # marker may claim what the cut removed (issue 16 item 1).
        chance = max(self.crash_chance, self.world.crash_after_truncation if self._truncated else 0.0)
        if chance and self.world.rng.random() < chance:
            raise _Crash
        self.node.disk.sync()
        self._synced = True

    def persist(self, ready: Ready) -> None:
        self._synced = self._truncated = False
        persist_ready(self, ready)
        if ready.entries and not self._synced:
            self.world.checker.wrote_unsynced(self.node, ready.entries)


class _Link:
    """The driver's Transport: the checker sees each message, then the
    network takes it."""

    def __init__(self, world: World, node: SimNode) -> None:
        self.world, self.node = world, node

    def send(self, to: int, msg: Message) -> None:
        self.world.checker.sending(self.node, to, msg)
        self.world.send(self.node.id, to, msg)


class _CheckedMachine:
    """The driver's StateMachine: the node's digest, the checker looking
    before and after each entry."""

    def __init__(self, world: World, node: SimNode) -> None:
        self.world, self.node = world, node

    def apply(self, entries: Sequence[Entry]) -> None:
        checker, node = self.world.checker, self.node
        for entry in entries:
            checker.applying(node, entry)
            node.sm.apply(entry)
            checker.applied(node, entry)

    def restore(self, snapshot: Snapshot) -> None:
        self.node.sm.restore(snapshot)
        self.world.checker.restored(self.node)

    def snapshot(self) -> bytes:
        return self.node.sm.snapshot_data(self.world.snapshot_filler)
