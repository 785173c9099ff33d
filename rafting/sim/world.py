"""The simulated world: nodes, their disks, and the network between them.

Everything is driven by one `random.Random(seed)`, so a run replays exactly.
Time is the tick; every live, unpaused node is ticked once per tick.  The
network holds messages in a heap keyed by delivery tick, so random delays
reorder them; it can drop, duplicate and cut links one way or both.  A disk
keeps what a real one keeps: the hard state and snapshot are written
atomically and durably, appended entries only once synced, so a crash in
the middle of persisting a Ready may lose an unsynced suffix; it refuses
what DiskStorage refuses.  With `disk_root`, nodes use the real DiskStorage
instead (rafting/sim/real_disk.py).  Several messages may be stepped before a
Ready is taken, as the agent does with what one read brought.

The driver follows the core's contract (rafting/raft/node.py): apply the
committed entries (allowed before persisting, since they must already be
durable -- and checked to be), send a leader's early messages, persist (a
crash may strike here), then send the rest, then advance.
"""

from __future__ import annotations

import hashlib
import heapq
import random
from dataclasses import dataclass, field, replace
from pathlib import Path

from rafting.raft import ClusterConfig, Entry, HardState, RaftNode, RaftSettings, Ready, Snapshot
from rafting.sim.canaries import node_class
from rafting.sim.checks import Checker
from rafting.sim.real_disk import RealDisk


@dataclass
class Disk:
    hard_state: HardState = HardState()
    snapshot: Snapshot | None = None
    entries: list[Entry] = field(default_factory=list)
    synced: int = 0  # entries[:synced] survive a crash

    @property
    def snapshot_index(self) -> int:
        return self.snapshot.meta.last_included_index if self.snapshot else 0

    def holds(self, entry: Entry) -> bool:
        """Is `entry` durable here (synced, or inside the snapshot)?"""
        if entry.index <= self.snapshot_index:
            return True
        pos = entry.index - self.snapshot_index - 1
        return pos < self.synced and self.entries[pos].term == entry.term

    # The disk refuses what DiskStorage refuses (rafting/storage/disk.py), with
    # the same exception, so a Ready the real store would choke on fails here.

    def save_snapshot(self, snap: Snapshot) -> None:
        index, term = snap.meta.last_included_index, snap.meta.last_included_term
        if index < self.snapshot_index:
            raise ValueError(f"snapshot through {index} is older than the one stored (through {self.snapshot_index})")
        pos = index - self.snapshot_index - 1
        if 0 <= pos < len(self.entries) and self.entries[pos].term == term:
            self.entries = self.entries[pos + 1 :]
            self.synced = max(self.synced - pos - 1, 0)
        elif index > self.snapshot_index:
            self.entries, self.synced = [], 0
        self.snapshot = snap

    def truncate_from(self, index: int) -> None:
        if index <= self.snapshot_index:
            raise ValueError(f"cannot truncate from {index}: entries through {self.snapshot_index} are in the snapshot")
        keep = index - self.snapshot_index - 1
        del self.entries[keep:]
        self.synced = min(self.synced, keep)

    def append(self, entries: list[Entry]) -> None:
        for entry in entries:
            expected = self.snapshot_index + len(self.entries) + 1
            if entry.index != expected:
                raise ValueError(f"entry index {entry.index} does not follow the log (expected {expected})")
            self.entries.append(entry)

    def crash(self, rng: random.Random) -> None:
        """Lose some of what was appended but not synced."""
        keep = rng.randint(self.synced, len(self.entries))
        del self.entries[keep:]
        self.synced = len(self.entries)

    def lose_synced_tail(self, rng: random.Random) -> bool:
        """Amnesia: damage to records that were synced -- bit rot, a bad
        sector -- which recovery repairs by cutting the log there.  As
        DiskStorage does on finding it, mark the hard state: this node may
        have acknowledged what it lost (rafting/raft/node.py, `_abstaining`)."""
        if not self.synced:
            return False
        keep = rng.randint(max(0, self.synced - 8), self.synced - 1)
        del self.entries[keep:]
        self.synced = keep
        hs = self.hard_state
        if hs.term:
            self.hard_state = replace(hs, lost_tail_term=hs.term)
        return True

    @property
    def lost_tail_term(self) -> int:
        return self.hard_state.lost_tail_term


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
    disk: Disk = field(default_factory=Disk)
    raft: RaftNode | None = None
    sm: StateMachine | None = None
    paused: bool = False
    held: list = field(default_factory=list)  # messages that arrived while paused
    incarnation: int = 0

    @property
    def alive(self) -> bool:
        return self.raft is not None

    @property
    def abstaining(self) -> bool:
        """Lost acknowledged entries and has not caught up since."""
        return bool(self.raft.lost_tail_term if self.raft is not None else self.disk.lost_tail_term)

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
        self.max_delay = 1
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
            disk = RealDisk(self.disk_root / str(node_id)) if self.disk_root is not None else Disk()
            node = self.nodes[node_id] = SimNode(node_id, disk)
            node.initial_config = initial_config or ClusterConfig(frozenset())
        if not node.alive:
            self._boot(node)
        return node

    def _boot(self, node: SimNode) -> None:
        node.incarnation += 1
        if hasattr(node.disk, "reopen"):
            node.disk.reopen()  # the real DiskStorage recovers its directory
        rng = random.Random(self.rng.getrandbits(64))
        node.raft = node_class(self.canaries)(
            node.id, self.settings, rng, initial_config=node.initial_config,
            hard_state=node.disk.hard_state, snapshot=node.disk.snapshot,
            entries=list(node.disk.entries),
        )
        node.sm = StateMachine(node.disk.snapshot)
        node.paused = False
        node.held = []
        self.checker.booted(node)
        self.process(node)

    def crash(self, node_id: int, amnesia: bool = False) -> None:
        """Kill the node; with `amnesia` it also loses records it had synced."""
        node = self.nodes[node_id]
        if node.alive:
            node.last_config = node.raft.log.config  # approximately what it would recover
            node.raft = node.sm = None
            node.disk.crash(self.rng)
            if amnesia:
                node.disk.lose_synced_tail(self.rng)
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
        """Drain the node's Ready queue, following the core's contract."""
        raft = node.raft
        while raft is not None and raft.has_ready():
            rd: Ready = raft.ready()
            # 3 (allowed first). Restore and apply what is committed; it must be durable already.
            if rd.snapshot is not None and rd.restore:
                node.sm.restore(rd.snapshot)
                self.checker.restored(node)
            for entry in rd.committed:
                self.checker.applying(node, entry)
                node.sm.apply(entry)
                self.checker.applied(node, entry)
            # 0. A leader replicates while it writes.
            for dst, msg in rd.early_messages:
                self.send(node.id, dst, msg)
            # 1. Persist.
            disk = node.disk
            if rd.snapshot is not None:
                self.checker.saving_snapshot(node, rd.snapshot)
                disk.save_snapshot(rd.snapshot)
            if rd.truncate_from is not None:
                disk.truncate_from(rd.truncate_from)
            if rd.entries:
                self.checker.appending(node, rd.entries)
                disk.append(rd.entries)
            if rd.hard_state is not None:
                self.checker.saving_hard_state(node, rd.hard_state)
                disk.hard_state = rd.hard_state
            if crash_mid_persist and self.rng.random() < crash_mid_persist:
                self.crash(node.id)
                return
            disk.synced = len(disk.entries)
            # 2. Send.
            for dst, msg in rd.messages:
                self.checker.sending(node, dst, msg)
                self.send(node.id, dst, msg)
            # 4. Acknowledge.
            raft.advance(rd)
            self.checker.after_step(node)

    def send(self, src: int, dst: int, msg) -> None:
        rng = self.rng
        if rng.random() < self.drop:
            return
        copies = 2 if rng.random() < self.duplicate else 1
        for _ in range(copies):
            self._seq += 1
            heapq.heappush(self.queue, (self.now + rng.randint(0, self.max_delay), self._seq, src, dst, msg))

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
