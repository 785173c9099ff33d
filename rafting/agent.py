"""One agent process: a Raft core, its disk, its sockets and its formation.

The loop is the core's contract (rafting/raft/node.py) and nothing more:
messages, ticks and proposals go into the core; after each batch the agent
drains the core's Ready -- persist (one fsync for the whole batch: group
commit), send, apply, advance.  Messages that arrive in the same turn of the
event loop are stepped together before the Ready is taken, so under load one
fsync covers many of them.  No Raft decision is made here.

The formation rides on top: committed entries go to the replicated `Swarm`,
and the leader proposes the next frame once the last one is applied and dt
has passed (leader control), or closes each frame at its deadline with the
inputs the agents sent it (agent control).  Every node writes what it
applies to `applied.csv` and `positions.csv`, and what it sees of roles,
terms and silent peers to `events.csv`.
"""

from __future__ import annotations

import asyncio
import logging
import os
import random
import signal
import statistics
import time
from collections import deque
from pathlib import Path

from rafting.aio import wait_set
from rafting.cluster_file import format_address, parse_address
from rafting.formation import (
    Swarm, add_agent_command, draw_position, formation_command, init_command, remove_agent_command,
)
from rafting.net import AdminClient, NetError, ProtocolError, Transport
from rafting.raft import (
    AppendEntries, AppendEntriesResponse, ClusterConfig, ConfigChangeRefused, EntryKind, NotLeader, RaftNode, Role,
)
from rafting.raft_wire import CodecError, decode, encode
from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, CsvLog, EventLog
from rafting.settings import Settings
from rafting.storage import DiskStorage, StorageError
from rafting.waiters import ProposalLost, Waiters

log = logging.getLogger(__name__)

LEARNER_TICK_S = 0.1  # how often a node whose ticks do not matter (a learner) wakes
LEARNER_NICE = 10  # how much lower a learner's CPU priority is (see _set_priority)
LATE_TICKS = 2  # how far a late loop turn may move a follower's election timer
EXIT_INTERNAL_ERROR = 5  # an unexpected exception in the loop or a background task


class Agent:
    def __init__(self, node_id: int, settings: Settings, data_dir: Path, token: str,
                 peers: dict[int, tuple[str, int]] | None = None, join: bool = False,
                 parent_pid: int | None = None) -> None:
        self.id = node_id
        self.settings = settings
        self.dir = Path(data_dir)
        self.token = token
        self._peers = dict(peers or {})
        self._config_addresses: tuple[object, dict[int, tuple[str, int]]] = (None, {})
        self._join = join
        self._parent_pid = parent_pid
        self._stopping = asyncio.Event()
        self._wake_frames = asyncio.Event()
        self._base_nice = self._nice = os.getpriority(os.PRIO_PROCESS, 0)
        self.exit_code = 0
        self._process_scheduled = False
        self._last_heard: dict[int, float] = {}
        self._silent: set[int] = set()
        self._role = (None, None)
        self._config = None
        self._proposed_frame = -1
        self._proposed_at = 0.0
        self._frame_started = 0.0
        self._init_proposed_term = -1
        self._latencies: deque[float] = deque(maxlen=10000)
        self._latency_cache: tuple[float, dict] = (0.0, {})
        self._waiters = Waiters()  # proposals with `wait`, by (index, term)
        self._leader_client: AdminClient | None = None
        self._input_sent_frame = -1
        self._reachable: set[int] = set()  # peers the transport can send to
        self._t0 = time.monotonic()
        self._first_append: float | None = None  # when we first accepted a leader's AppendEntries
        self._failed = False  # a Ready could not be carried out: touch nothing more

    # --- addresses ------------------------------------------------------------

    def address_of(self, node_id: int) -> tuple[str, int]:
        """The address the latest configuration gives (a node that joined
        from another host), else the founders' (cluster file or --peers),
        else host:base_port+id."""
        raft = getattr(self, "raft", None)
        if raft is not None and raft.config.addresses:
            if self._config_addresses[0] is not raft.config:
                self._config_addresses = (raft.config, {n: parse_address(a, f"node {n}'s address")
                                                        for n, a in raft.config.addresses})
            if node_id in self._config_addresses[1]:
                return self._config_addresses[1][node_id]
        return self._peers.get(node_id) or self.settings.address(node_id)

    @property
    def address(self) -> str:
        host, port = self.address_of(self.id)
        return f"{host}:{port}"

    # --- life -------------------------------------------------------------------

    async def run(self) -> int:
        try:
            self._open()
        except StorageError as exc:
            log.error("cannot open storage: %s", exc)
            return 2
        try:
            await self.transport.start()
        except NetError as exc:
            log.error("%s", exc)
            self.storage.close()
            return 3
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.stop)
        log.info("node %d listening on %s (term %d, %d entries, config %s)", self.id, self.address,
                 self.raft.term, self.raft.log.last_index, sorted(self.raft.config.voters))
        self._event("start", f"pid {os.getpid()}")
        if self.raft.lost_tail_term:
            self._event("abstain", f"lost acknowledged entries in term {self.raft.lost_tail_term}: no vote "
                        "until caught up with a leader of a later term")
        tasks = [self._spawn(self._ticker(), "ticker"), self._spawn(self._frames(), "frames")]
        if self._parent_pid:
            tasks.append(self._spawn(self._watch_parent(), "watch-parent"))
        self._process()
        await self._stopping.wait()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await self._shutdown()
        return self.exit_code

    def _spawn(self, coro, name: str) -> asyncio.Task:
        """A background task whose end, unless we are stopping, stops the
        node: none may die silently while the process lives on."""
        task = asyncio.create_task(coro, name=f"node {self.id} {name}")
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task) -> None:
        if task.cancelled() or self._stopping.is_set():
            return
        exc = task.exception()
        if exc is None:
            log.critical("background task %r ended unexpectedly; stopping", task.get_name())
        else:
            log.critical("background task %r failed; stopping", task.get_name(), exc_info=exc)
        self.stop(EXIT_INTERNAL_ERROR)

    def stop(self, code: int = 0) -> None:
        if not self._stopping.is_set():
            self.exit_code = code
            self._stopping.set()

    def _open(self) -> None:
        s = self.settings
        self.dir.mkdir(parents=True, exist_ok=True)
        self.storage = DiskStorage.open(self.dir / "raft", fsync=s.cluster.fsync)
        founders = sorted(range(s.cluster.agents) if not self._peers else self._peers)
        # The first `voting_set()` founders vote; the rest are learners (thesis §4.2.1).
        voters = frozenset(founders[:s.cluster.voting_set()])
        initial = ClusterConfig(frozenset()) if self._join else ClusterConfig(voters, frozenset(founders) - voters)
        self.raft = RaftNode(
            self.id, s.raft(), random.Random(int.from_bytes(os.urandom(8), "big")),
            initial_config=initial, hard_state=self.storage.hard_state,
            snapshot=self.storage.snapshot, entries=list(self.storage.entries),
        )
        snap = self.storage.snapshot
        self.swarm = Swarm.restore(snap.data) if snap and snap.data else Swarm(s.formation)
        self.applied_csv = CsvLog(self.dir / "applied.csv", APPLIED_FIELDS)
        self.positions_csv = CsvLog(self.dir / "positions.csv", POSITION_FIELDS)
        self.events = EventLog(self.dir / "events.csv")
        self._applied_written = self.applied_csv.last_key() or 0
        self._frame_written = self.positions_csv.last_key()
        self.transport = Transport(
            self.id, self.address_of(self.id), self._peer_addresses(), s.cluster.cluster_id, self.token,
            on_message=self._on_message, on_admin=self._on_admin, on_peer_down=self._on_peer_down,
        )

    async def _shutdown(self) -> None:
        self._event("stop", f"exit code {self.exit_code}")
        if self._leader_client is not None:
            await self._leader_client.close()
        await self.transport.close()
        try:
            self.storage.close()
        except StorageError as exc:
            log.error("closing storage: %s", exc)
        for f in (self.applied_csv, self.positions_csv, self.events):
            f.close()

    async def _watch_parent(self) -> None:
        """Die with the supervisor: nodes never outlive it as orphans."""
        while True:
            await asyncio.sleep(0.25)
            if os.getppid() != self._parent_pid:
                log.warning("supervisor %d is gone; stopping", self._parent_pid)
                self.stop()
                return

    # --- the loop ---------------------------------------------------------------

    def _on_message(self, sender: int, payload: bytes) -> None:
        try:
            message = decode(payload)
        except CodecError as exc:
            raise ProtocolError(f"bad Raft message: {exc}") from None
        self._last_heard[sender] = time.monotonic()
        if sender not in self._reachable:
            # A leader adding us knows us before we know it: answer it anyway.
            self._reachable.add(sender)
            self.transport.add_peer(sender, self.address_of(sender))
        try:
            self.raft.step(sender, message)
        except Exception:
            # Not the peer's fault: a bug here must stop the node, not just
            # the one connection the transport would close.
            log.critical("stepping a message from node %d failed; stopping", sender, exc_info=True)
            self._failed = True
            self.stop(EXIT_INTERNAL_ERROR)
            return
        self._schedule()

    def _on_peer_down(self, peer: int) -> None:
        if peer == self.raft.leader_id and self.raft.role is Role.FOLLOWER:
            log.info("lost the connection to leader %d; campaigning early", peer)
            self.raft.leader_unreachable()
            self._schedule()

    def _schedule(self) -> None:
        """Process once at the end of this turn of the loop: one Ready, one
        fsync, for everything that arrived meanwhile."""
        if not self._process_scheduled:
            self._process_scheduled = True
            asyncio.get_running_loop().call_soon(self._process)

    async def _ticker(self) -> None:
        """Feed the core one tick per `tick_ms` of wall time.  A learner (or
        a node outside the cluster) never campaigns, so it wakes ten times
        less often and is fed its ticks in a batch: in a swarm of a hundred
        processes on two cores, idle wake-ups are what starves the voters."""
        tick = self.settings.timing.tick_ms / 1000
        start, done = time.monotonic(), 0
        while True:
            due = int((time.monotonic() - start) / tick)
            late = due - done
            if late > 1 and self._counts_time():
                # The loop was late (starved, or stopped).  What arrived meanwhile
                # -- the leader's heartbeats, the followers' answers -- is stepped
                # first: the readers were woken in this same turn, one yield lets
                # them run.  Then the election timer moves at most LATE_TICKS: our
                # own lateness is not the leader's silence (no storms under load).
                await asyncio.sleep(0)
                late = min(late, 10 if self.raft.role is Role.LEADER else LATE_TICKS)
            for _ in range(min(late, 10)):
                self.raft.tick()
            if due - done > self.raft.settings.election_ticks_min:
                # We were stopped (SIGSTOP) or starved: our silence, not theirs.
                now = time.monotonic()
                self._last_heard = {p: now for p in self._last_heard}
            done = due
            self._watch_followers()
            self._process()
            step = tick if self._counts_time() else LEARNER_TICK_S
            await asyncio.sleep(max(0.0, start + done * tick + step - time.monotonic()))

    def _counts_time(self) -> bool:
        """Do this node's ticks matter now: is it a voter (it may campaign) or the leader?"""
        return self.raft.is_voter or self.raft.role is not Role.FOLLOWER

    def _process(self) -> None:
        self._process_scheduled = False
        if self._failed:
            return
        raft = self.raft
        wire = _Wire()
        try:
            while raft.has_ready():
                rd = raft.ready()
                for dst, message in rd.early_messages:  # replicate while we write
                    self.transport.send(dst, wire.encode(message))
                self.storage.persist(rd)
                for dst, message in rd.messages:
                    self.transport.send(dst, wire.encode(message))
                    if self._first_append is None and type(message) is AppendEntriesResponse and message.success:
                        self._first_append = time.monotonic()
                        self._event("first-append", f"{(self._first_append - self._t0) * 1000:.1f} ms after start")
                if rd.snapshot is not None and rd.restore:
                    self.swarm = Swarm.restore(rd.snapshot.data)
                    self._waiters.skipped_through(rd.snapshot.meta.last_included_index,
                                                  rd.snapshot.meta.last_included_term)
                    self._event("snapshot", f"installed from the leader at index {rd.snapshot.meta.last_included_index}")
                for peer, believed, last in rd.lost_tails:
                    self._event("lost-tail", f"acknowledged index {believed} but holds only {last}; "
                                "replicating again from there", node=peer)
                self._apply(rd.committed)
                raft.advance(rd)
            self._observe()
        except StorageError as exc:
            log.critical("storage failed, stopping rather than carrying on: %s", exc)
            self._failed = True
            self.stop(4)
            return
        except Exception:
            # A Ready taken and not carried out leaves memory and disk apart:
            # every later Ready would build on a log that is not on disk.
            log.critical("processing a Ready failed; stopping before memory and disk drift apart",
                         exc_info=True)
            self._failed = True
            self.stop(EXIT_INTERNAL_ERROR)

    def _apply(self, committed) -> None:
        rows = []
        for entry in committed:
            outcome = None
            if entry.kind is EntryKind.NORMAL:
                before = self.swarm.frame
                outcome = self.swarm.apply(entry.data)
                if outcome.applied and (self.swarm.frame != before or outcome.kind == "init"):
                    self._write_frame()
            if entry.index > self._applied_written:
                kind = outcome.kind if outcome is not None else entry.kind.name.lower()
                rows.append((entry.index, entry.term, kind, self.swarm.digest()))
                self._applied_written = entry.index
            self._waiters.applied(entry.index, entry.term)
        if rows:
            self.applied_csv.write_many(rows)
        if committed and self.raft.snapshot_due():
            index = self.raft.applied_index
            self.raft.compact(index, self.swarm.snapshot())
            self._event("snapshot", f"compacted the log up to index {index}")

    def _write_frame(self) -> None:
        frame = self.swarm.frame
        if self._frame_written is not None and frame <= self._frame_written:
            return  # written before a restart
        # A voter writes the whole swarm; a learner -- most nodes of a large
        # swarm -- only its own agent (applied.csv's digests still compare whole
        # states): writing every agent on every node made the CSV the largest
        # cost per frame, N^2 rows a frame for the machine.
        own = not self.raft.is_voter and self.id in self.swarm.agents
        self.positions_csv.write_many(self.swarm.rows(only=self.id if own else None))
        self._frame_written = frame
        self._wake_frames.set()  # agent control: our input for the next frame is due
        if self._proposed_frame == frame and self.raft.role is Role.LEADER:
            self._latencies.append(time.monotonic() - self._proposed_at)

    # --- what the node sees -------------------------------------------------------

    def _event(self, kind: str, detail: str = "", node: int | None = None) -> None:
        node = self.id if node is None else node
        host, port = self.address_of(node)
        self.events.write(kind, self.swarm.frame, node, f"{host}:{port}", self.raft.term, detail)

    def _observe(self) -> None:
        raft = self.raft
        role = (raft.role, raft.term)
        if role != self._role:
            old = self._role[0]
            if raft.role is Role.CANDIDATE:
                self._event("candidate")
            elif raft.role is Role.LEADER:
                self._event("leader")
                self._wake_frames.set()
                self._silent.clear()
                now = time.monotonic()
                self._last_heard.update({p: now for p in raft.config.members})
            elif old is Role.LEADER:
                self._event("stepdown")
            self._role = role
        if raft.config != self._config:
            if self._config is not None:
                self._event("config", f"voters {sorted(raft.config.voters)} learners {sorted(raft.config.learners)}")
            self._config = raft.config
            self.transport.set_peers(self._peer_addresses())
            self._set_priority()

    def _set_priority(self) -> None:
        """Voters first: a learner runs LEARNER_NICE steps nicer, so when a
        hundred agents share two cores the few voters -- whose lateness can
        cost an election -- get the CPU first.  A promoted learner asks for
        its priority back (which needs CAP_SYS_NICE or RLIMIT_NICE; if it is
        refused, the node says so and runs on)."""
        want = self._base_nice if self.raft.is_voter or not self.raft.config.voters else \
            min(19, self._base_nice + LEARNER_NICE)
        if want == self._nice:
            return
        try:
            os.setpriority(os.PRIO_PROCESS, 0, want)
            self._nice = want
        except OSError as exc:
            log.warning("cannot change this node's CPU priority to nice %d: %s", want, exc)

    def _peer_addresses(self) -> dict[int, tuple[str, int]]:
        """Whom to keep a connection to.  A voter may lead, so it reaches
        every member; a learner only ever answers the leader and never asks
        for votes, so it reaches the voters alone: N*V connections, not N*N."""
        config = self.raft.config
        if self.raft.is_voter or not config.voters:
            members = set(config.members) | set(self._peers)
        else:
            members = set(config.voters)
        if self.raft.leader_id is not None:
            members.add(self.raft.leader_id)
        self._reachable = members - {self.id}
        return {p: self.address_of(p) for p in self._reachable}

    def _watch_followers(self) -> None:
        """As leader, name a follower silent for an election timeout a
        `failure`, and its return a `recovery` (the paper's Table III)."""
        if self.raft.role is not Role.LEADER:
            return
        now = time.monotonic()
        limit = self.settings.timing.election_min_ms / 1000
        for peer in self.raft.config.members - {self.id}:
            quiet = now - self._last_heard.get(peer, now) > limit
            if quiet and peer not in self._silent:
                self._silent.add(peer)
                self._event("failure", "silent for an election timeout", node=peer)
                if self.settings.cluster.leave_on_failure:
                    self._leave_formation(peer)
            elif not quiet and peer in self._silent:
                self._silent.discard(peer)
                self._event("recovery", "heard from again", node=peer)

    def _leave_formation(self, peer: int) -> None:
        formation = [a for a in self.swarm.formation if a != peer and a not in self._silent]
        if peer in self.swarm.formation and formation:
            self._propose_quietly(formation_command(formation))

    # --- the formation -------------------------------------------------------------

    async def _frames(self) -> None:
        """The leader looks ten times a frame whether the next is due; the
        others only need to send their own input once a frame is applied
        (agent control), so they sleep until woken (see _write_frame)."""
        period = self.settings.formation.dt
        while True:
            if self.raft.role is Role.LEADER:
                await asyncio.sleep(period / 10)
            else:
                await wait_set(self._wake_frames, period / 2)
                self._wake_frames.clear()
            try:
                self._drive_frame(period)
            except (NotLeader, ConfigChangeRefused):
                pass
            self._process()

    def _drive_frame(self, period: float) -> None:
        raft, swarm, now = self.raft, self.swarm, time.monotonic()
        limit = self.settings.cluster.frames
        if self.settings.formation.control == "agents" and swarm.initialized and self.id in swarm.agents:
            self._send_own_input()
        if not raft.term_started:
            return  # only a leader whose term has begun (its no-op committed) drives
        if not swarm.initialized:
            if self._init_proposed_term != raft.term:
                agents = sorted(raft.config.members)  # learners are agents too
                self._init_proposed_term = raft.term
                raft.propose(init_command(agents, settings=swarm.settings))
            return
        if limit and swarm.frame >= limit:
            return
        waiting = self._proposed_frame > swarm.frame and now - self._proposed_at < 1.0
        if waiting or now - self._frame_started < period:
            return
        self._frame_started = now if now - self._frame_started > 2 * period else self._frame_started + period
        command = swarm.next_step_command() if swarm.settings.control == "leader" else swarm.next_close_command()
        raft.propose(command)
        self._proposed_frame, self._proposed_at = swarm.frame + 1, now

    def _send_own_input(self) -> None:
        swarm = self.swarm
        if self._input_sent_frame == swarm.frame + 1:
            return
        self._input_sent_frame = swarm.frame + 1
        command = swarm.next_input_command(self.id)
        if self.raft.role is Role.LEADER:
            self.raft.propose(command)
        elif self.raft.leader_id is not None:
            asyncio.ensure_future(self._forward(command, self.raft.leader_id))

    async def _forward(self, data: bytes, leader: int) -> None:
        """Agent control: an agent's own input goes to the leader over the
        admin protocol (a follower refuses proposals; see rafting/raft/node.py)."""
        try:
            if self._leader_client is None or self._leader_client.addr != self.address_of(leader):
                if self._leader_client is not None:
                    await self._leader_client.close()
                self._leader_client = AdminClient(self.address_of(leader), self.settings.cluster.cluster_id, self.token)
            await self._leader_client.request({"op": "propose", "data": data})
        except Exception as exc:  # the leader may be gone; the next frame retries
            log.debug("forwarding input to %d failed: %s", leader, exc)
            self._input_sent_frame = -1

    def _propose_quietly(self, data: bytes) -> int | None:
        try:
            index = self.raft.propose(data)
        except NotLeader:
            return None
        self._schedule()
        return index

    # --- admin -------------------------------------------------------------------------

    async def _on_admin(self, request: dict) -> dict:
        op = request.get("op")
        handler = getattr(self, f"_admin_{op}", None) if isinstance(op, str) else None
        if handler is None:
            return {"error": f"unknown op {op!r}"}
        try:
            result = handler(request)
            if asyncio.iscoroutine(result):
                result = await result
        except NotLeader as exc:
            return {"error": str(exc), "leader": exc.leader_hint}
        except (ConfigChangeRefused, ValueError, KeyError, TypeError) as exc:
            return {"error": f"{type(exc).__name__}: {exc}"}
        self._schedule()
        return result

    def _admin_status(self, request: dict) -> dict:
        raft, swarm = self.raft, self.swarm
        status = raft.status()
        status.update(
            pid=os.getpid(), address=self.address, frame=swarm.frame, initialized=swarm.initialized,
            formation=list(swarm.formation), agents=list(swarm.agents),
            max_error=_max_error(swarm),
            progress={str(p): pr.match for p, pr in raft.progress.items()},
            silent=sorted(self._silent), latency_ms=self._latency_summary(),
            snapshot_index=raft.log.snapshot_index,
            membership=_membership(raft.config, self.id), config_index=raft.log.config_index,
        )
        return status

    def _latency_summary(self) -> dict:
        """Percentiles of propose -> applied for the frames this node led;
        recomputed at most once a second, since status is polled often."""
        now = time.monotonic()
        if now - self._latency_cache[0] >= 1.0 or self._latency_cache[1].get("count", 0) == 0:
            ms = sorted(x * 1000 for x in self._latencies)
            pick = lambda q: ms[min(len(ms) - 1, int(len(ms) * q))]  # noqa: E731
            summary = {"count": len(ms), "p50": statistics.median(ms), "p90": pick(0.9), "p99": pick(0.99)} if ms else {}
            self._latency_cache = (now, summary)
        return self._latency_cache[1]

    def _admin_transfer(self, request: dict) -> dict:
        target = request.get("target")
        target = self.raft.transfer_leadership(None if target is None else int(target))
        self._event("transfer", f"leadership to {target}")
        return {"ok": True, "target": target}

    def _admin_add_learner(self, request: dict) -> dict:
        address = request.get("address")
        if address is not None:
            address = format_address(parse_address(address, "address"))  # refused here, not in the log
        return {"index": self.raft.add_learner(int(request["id"]), address)}

    def _admin_promote(self, request: dict) -> dict:
        return {"index": self.raft.promote(int(request["id"]))}

    def _admin_demote(self, request: dict) -> dict:
        return {"index": self.raft.demote(int(request["id"]))}

    def _admin_remove(self, request: dict) -> dict:
        return {"index": self.raft.remove(int(request["id"]))}

    def _admin_join_formation(self, request: dict) -> dict:
        """Put an agent into the formation: a known one back in, a new one
        added at a position drawn from the run's seed."""
        agent = int(request["id"])
        if agent in self.swarm.agents:
            formation = sorted(set(self.swarm.formation) | {agent})
            return {"index": self.raft.propose(formation_command(formation))}
        position = draw_position(self.swarm.settings, agent)
        return {"index": self.raft.propose(add_agent_command(agent, position))}

    def _admin_leave_formation(self, request: dict) -> dict:
        return {"index": self.raft.propose(remove_agent_command(int(request["id"])))}

    def _admin_formation(self, request: dict) -> dict:
        return {"index": self.raft.propose(formation_command([int(a) for a in request["agents"]]))}

    def _admin_partition(self, request: dict) -> dict:
        peers = [int(p) for p in request.get("peers", [])]
        self.transport.block(peers)
        self._event("partition", f"dropping traffic with {sorted(peers)}")
        return {"ok": True}

    def _admin_heal(self, request: dict) -> dict:
        self.transport.heal()
        self._event("heal")
        return {"ok": True}

    def _admin_shutdown(self, request: dict) -> dict:
        asyncio.get_running_loop().call_later(0.05, self.stop)
        return {"ok": True}

    async def _admin_propose(self, request: dict) -> dict:
        """Propose `data`; with `wait`, answer once it is applied here, with
        the commit latency seen by this (leading) node.  The answer names
        the (index, term) the proposal got, and is a success only if the
        entry applied at that index has that term (rafting/waiters.py);
        otherwise it is an error saying "superseded, retry"."""
        data = request["data"]
        if not isinstance(data, bytes):
            raise TypeError("data must be bytes")
        began = time.perf_counter()
        index = self.raft.propose(data)  # EntryTooLarge (a ValueError) past max_entry_bytes
        term = self.raft.term
        # The waiter exists before the entry can be applied (a lone node
        # commits it in the very next _process), and _schedule() rather than
        # _process() lets proposals that arrive in one turn share one fsync.
        if not request.get("wait"):
            self._schedule()
            return {"index": index, "term": term}
        timeout = float(request.get("timeout", 5.0))
        waiter = self._waiters.expect(index, term)
        self._schedule()
        try:
            async with asyncio.timeout(timeout):  # not wait_for: see rafting.aio
                await waiter
        except ProposalLost as exc:
            return {"error": str(exc), "outcome": exc.outcome, "index": index, "term": term}
        except TimeoutError:
            return {"error": f"not applied here within {timeout:g} s; outcome unknown (index {index}, term {term})",
                    "outcome": "unknown", "index": index, "term": term}
        finally:
            self._waiters.forget(index, waiter)
        return {"index": index, "term": term, "latency_ms": (time.perf_counter() - began) * 1000}


class _Wire:
    """Encode each distinct message once: a leader sends the same
    AppendEntries (or heartbeat) to every follower that is in step, and a
    hundred encodings of it were most of its work per frame.  Within one
    term a leader's log never changes under an index (§5.3, Leader
    Append-Only), so term, leader, prev index and term, entry count and
    commit name the message exactly."""

    __slots__ = ("_cache",)

    def __init__(self) -> None:
        self._cache: dict[tuple, bytes] = {}

    def encode(self, message) -> bytes:
        if type(message) is not AppendEntries:
            return encode(message)
        key = (message.term, message.leader_id, message.prev_log_index, message.prev_log_term,
               len(message.entries), message.leader_commit)
        data = self._cache.get(key)
        if data is None:
            data = self._cache[key] = encode(message)
        return data


def _membership(config: ClusterConfig, node_id: int) -> str:
    return "voter" if node_id in config.voters else "learner" if node_id in config.learners else "none"


def _max_error(swarm: Swarm) -> float | None:
    errors = [e for e in swarm.errors() if e == e]  # agents outside the formation have NaN
    return float(max(errors)) if errors else None
