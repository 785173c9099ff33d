"""One node of the swarm, wired: the Raft core, its disk, its sockets, and
the rooms the agent hangs on it.

The loop is the core's contract and nothing more: messages, ticks and
proposals go into the core; after each batch the Ready driver
(rafting/driver.py) carries out what it says -- persist (one fsync for the
whole batch: group commit), send, apply, advance.  Messages that arrive in
the same turn of the event loop are stepped together before the Ready is
taken, so under load one fsync covers many of them.  No Raft decision is
made here.  The node builds neither its disk nor its sockets: it is handed
them (as hashicorp/raft's NewRaft is handed its stores and transport), by
rafting/agent/build.py for a real node, so that a test can run several on
one event loop (cluster/testbed/inprocess.py).

    storage   DiskStorage (rafting/storage/)       raft     RaftNode (rafting/raft/)
    net       the TCP transport (rafting/net/)     wire     its Transport for the driver (peers.py)
    radio     the link model's positions (radio.py)
    machine   the formation's state machine        driver   the Ready driver
    frames    frame pacing                         inputs   input forwarding to the leader
    admin     the admin operations                 telemetry  events, status, latencies
"""

from __future__ import annotations

import asyncio
import logging
import os
import random
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, Protocol

from rafting.agent.admin import AdminHandlers
from rafting.agent.frames import FramePacer
from rafting.agent.inputs import InputForwarder
from rafting.agent.machine import FormationMachine
from rafting.addresses import AddressBook
from rafting.agent.peers import Address, Peers, WireTransport
from rafting.agent.radio import Radio
from rafting.agent.telemetry import Telemetry, failure_reason
from rafting.aio import wait_set
from rafting.driver import ReadyDriver
from rafting.formation import LawMismatch, formation_command
from rafting.net import ProtocolError, Transport as NetTransport
from rafting.net.link_model import LinkModel
from rafting.raft import ClusterConfig, NotLeader, RaftNode, Role
from rafting.raft_wire import CodecError, decode
from rafting.records import RecordError
from rafting.settings import Settings
from rafting.storage import DiskStorage, StorageError
from rafting.waiters import Waiters

log = logging.getLogger(__name__)

LEARNER_TICK_S = 1.0  # how often a node whose ticks do not matter (a learner) wakes
LEARNER_NICE = 19  # how much lower a learner's CPU priority is (see _set_priority)
AUTOGROUP = Path("/proc/self/autogroup")  # Linux's per-session CPU share (see set_session_nice)
LATE_TICKS = 2  # how far a late loop turn may move a node's election (or check-quorum) timer
EXIT_STORAGE_FAILED = 4  # a write or fsync failed (the log's, or a record's): the node stops rather than carrying on
EXIT_INTERNAL_ERROR = 5  # an unexpected exception in the loop or a background task
EXIT_LAW_MISMATCH = 6  # this node's copy of the user's law is not the swarm's: it stops rather than diverge


class TransportMaker(Protocol):
    """What a node is handed to get its transport: the TCP one of
    rafting/net/ bound to the node's id, cluster id, token and net settings
    (rafting/agent/build.py), wanting only what the node alone knows."""

    def __call__(self, listen: Address, peers: dict[int, Address], *, on_message: Callable[[int, bytes], None],
                 on_admin: Callable[[dict[str, Any]], dict[str, Any] | Awaitable[dict[str, Any]]],
                 on_peer_down: Callable[[int], None], links: LinkModel | None = None) -> NetTransport: ...


class AgentNode:
    def __init__(self, node_id: int, settings: Settings, data_dir: Path, token: str, storage: DiskStorage,
                 transport: TransportMaker, founders: dict[int, Address], join: bool, started: float,
                 stop: Callable[..., None], *, owns_process: bool = False) -> None:
        """Wire the node around `storage` (opened and recovered: its state
        is the node's to start from) and `transport` (called once, with the
        address to listen on -- the node's latest configuration may name it
        -- the peers to reach and the handlers of what comes in).  It builds
        neither: whoever builds it hands both in (rafting/agent/build.py for
        a real node), and closes `storage` if this raises.  Raises
        RecordError if its record files cannot be written (a full disk).
        `stop(code, reason)` stops the node.  `owns_process`: the node is
        the process (rafting/agent/process.py) and may set its CPU
        priority; a node run inside a test or a benchmark must not renice
        its host."""
        s = settings
        self._owns_process = owns_process
        self.id = node_id
        self.settings = settings
        self._stop = stop
        self.storage = storage
        ids = sorted(range(s.cluster.agents) if not founders else founders)
        # The first `voting_set()` founders vote; the rest are learners (thesis §4.2.1).
        voters = frozenset(ids[:s.cluster.voting_set()])
        initial = ClusterConfig(frozenset()) if join else ClusterConfig(voters, frozenset(ids) - voters)
        self.raft = RaftNode(
            node_id, s.raft.in_ticks(), random.Random(int.from_bytes(os.urandom(8), "big")),
            initial_config=initial, hard_state=storage.hard_state,
            snapshot=storage.snapshot, entries=list(storage.entries),
        )
        # A learner of a large swarm takes its low priority before it does
        # anything else: a hundred processes starting at once at the voters'
        # priority starved the voters into a second election.
        self._base_nice = self._nice = self._session_nice = os.getpriority(os.PRIO_PROCESS, 0)
        self._set_priority()
        self.waiters = Waiters()  # proposals with `wait`, by (index, term)
        self.peers = Peers(node_id, AddressBook.of(s, founders), self.raft)
        self.machine = FormationMachine(node_id, s.formation, storage.snapshot, data_dir, self.raft, self.waiters)
        self.telemetry = Telemetry(node_id, s, data_dir, self.raft, self.machine, self.peers, started)
        self.telemetry.on_record_error = self._storage_failed
        self.radio = Radio(node_id, s.links, self.machine, self.telemetry)
        self.net = transport(self.peers.address_of(node_id), self.peers.wanted(), on_message=self._on_message,
                             on_admin=self._on_admin, on_peer_down=self._on_peer_down, links=self.radio.model)
        self.net.set_shed_first(self.raft.config.learners)  # past the node-wide send budget (rafting/net/budget.py)
        self.telemetry.peer_gone = self.net.closed_by_peer  # the failure table's evidence (rafting/agent/silence.py)
        self.telemetry.on_lead = self._reach_peers
        self._reaching = (self.raft.role, self.raft.leader_id)  # what the transport's peers were chosen for
        self.wire = WireTransport(self.net, on_first_ack=self.telemetry.first_append)
        self.driver = ReadyDriver(self.raft, storage, self.wire, self.machine, compact=True, events=self.telemetry)
        self.inputs = InputForwarder(node_id, s, token, self.raft, self.machine, self.peers)
        self.frames = FramePacer(node_id, s, self.raft, self.machine, self.inputs, self.telemetry, self.process)
        self.machine.on_frame = self.frames.frame_written
        self.admin = AdminHandlers(self.raft, self.machine, self.telemetry, self.net, self.waiters,
                                   self._schedule, lambda: self._stop(0), self._process_now)
        self._tick_wake = asyncio.Event()  # the ticker of a learner sleeps on it (see ticker)
        self._process_scheduled = False
        self._failed = False  # a Ready could not be carried out: touch nothing more

    # --- what comes in ------------------------------------------------------------

    def _on_message(self, sender: int, payload: bytes) -> None:
        try:
            message = decode(payload)
        except CodecError as exc:
            raise ProtocolError(f"bad Raft message: {exc}") from None
        self.telemetry.heard_from(sender)  # one we keep no link to is answered on its own connection (transport.py)
        try:
            self.raft.step(sender, message)
        except Exception:
            # Not the peer's fault: a bug here must stop the node, not just
            # the one connection the transport would close.
            log.critical("stepping a message from node %d failed; stopping", sender, exc_info=True)
            self._failed = True
            self._stop(EXIT_INTERNAL_ERROR)
            return
        self._schedule()

    def _on_admin(self, request: dict[str, Any]) -> dict[str, Any] | Awaitable[dict[str, Any]]:
        return self.admin.handle(request)

    def _on_peer_down(self, peer: int) -> None:
        if peer == self.raft.leader_id and self.raft.role is Role.FOLLOWER:
            early = self.raft.leader_unreachable()
            # A learner, or a node that abstains, never campaigns: say so.
            log.info("lost the connection to leader %d; %s", peer,
                     "campaigning early" if early else "waiting for a new leader (this node does not campaign)")
            self._schedule()

    async def ticker(self) -> None:
        """Feed the core one tick per `tick_ms` of wall time.  A node whose
        ticks do not matter now (a learner, or a node outside the cluster:
        it never campaigns) wakes once every LEARNER_TICK_S and is fed the
        ticks due in a batch: in a swarm of a hundred processes on two cores,
        idle wake-ups are what starves the voters.  A configuration change
        (a learner promoted, its own removal appended) wakes it at once
        (`_observe`), so the ticks count again from that moment."""
        tick = self.settings.raft.tick_ms / 1000
        start, done, expected = time.monotonic(), 0, 1
        while True:
            due = int((time.monotonic() - start) / tick)
            late = due - done
            counts = self._counts_time()
            if late > 1 and counts:
                # The loop was late (starved, or stopped).  What arrived meanwhile
                # -- the leader's heartbeats, the followers' answers -- is stepped
                # first: the readers were woken in this same turn, one yield lets
                # them run.  Then the election timer moves at most LATE_TICKS: our
                # own lateness is not the leader's silence (no storms under load).
                await asyncio.sleep(0)
                late = min(late, LATE_TICKS)
            for _ in range(min(late, max(10, 2 * expected))):
                self.raft.tick()
            if due - done > self.raft.settings.election_ticks_min + expected - 1:
                self.telemetry.forget_silence()  # we were stopped (SIGSTOP) or starved
            done = due
            self.telemetry.watch_followers(self._leave_formation if self.settings.cluster.leave_on_failure else None)
            self.process()
            if self._owns_process and self._session_nice != (want := self._wanted_nice()):
                self._set_session_priority(want)  # the kernel asked for it again later (set_session_nice)
            if self._counts_time():
                expected = 1
                await asyncio.sleep(max(0.0, start + (done + 1) * tick - time.monotonic()))
            else:
                expected = max(1, round(LEARNER_TICK_S / tick))
                await wait_set(self._tick_wake, max(0.0, start + done * tick + LEARNER_TICK_S - time.monotonic()))
                self._tick_wake.clear()

    def _counts_time(self) -> bool:
        """Do this node's ticks matter now: is it a voter (it may campaign), the
        leader, or a voter whose removal is appended but not committed (it
        still campaigns: rafting/raft/elections.py `_may_campaign`)?"""
        raft = self.raft
        if raft.is_voter or raft.role is not Role.FOLLOWER:
            return True
        log = raft.log
        return log.config_index > raft.commit_index and self.id in log.config_at(log.config_index - 1).voters

    # --- the Ready ----------------------------------------------------------------

    def _schedule(self) -> None:
        """Process once at the end of this turn of the loop: one Ready, one
        fsync, for everything that arrived meanwhile."""
        if not self._process_scheduled:
            self._process_scheduled = True
            asyncio.get_running_loop().call_soon(self.process)

    def process(self) -> None:
        self._process_scheduled = False
        if self._failed:
            return
        self.wire.begin_batch()
        try:
            self.machine.check_law()
            self.driver.process()
            self._observe()
        except (StorageError, RecordError) as exc:
            self._storage_failed(exc)
        except LawMismatch as exc:
            log.critical("stopping, applying nothing more: %s", exc)
            self._failed = True
            self._stop(EXIT_LAW_MISMATCH, f"law mismatch: {exc}")
        except Exception:
            # A Ready taken and not carried out leaves memory and disk apart:
            # every later Ready would build on a log that is not on disk.
            log.critical("processing a Ready failed; stopping before memory and disk drift apart",
                         exc_info=True)
            self._failed = True
            self._stop(EXIT_INTERNAL_ERROR)

    def _process_now(self) -> bool:
        """Carry out the core's Ready now, not at the end of this turn (an
        admin op that answers only once what it changed is durable); False
        if that failed."""
        self.process()
        return not self._failed

    def _storage_failed(self, exc: Exception) -> None:
        """A write to the log or to a record failed (a full disk, say): the
        records are on the same disk as the log, and a node that carried on
        without them would leave a run nobody can check."""
        if self._failed:
            return
        reason = failure_reason(exc)
        log.critical("storage failed, stopping rather than carrying on: %s (%s)", reason, exc)
        self._failed = True
        self._stop(EXIT_STORAGE_FAILED, reason)

    def _observe(self) -> None:
        changes = self.telemetry.observe()
        if changes.leader:
            self.frames.wake.set()
        if changes.config:
            if self._counts_time():
                self._tick_wake.set()  # promoted (say): a learner's ticker sleeps long, wake it
            self._reach_peers()
            self.net.set_shed_first(self.raft.config.learners)
            self._set_priority()
        elif (self.raft.role, self.raft.leader_id) != self._reaching:
            self._reach_peers()

    def _reach_peers(self) -> None:
        """Keep a connection to whom this node sends to now (Peers.wanted):
        asked again when the configuration, this node's role or its leader
        changes."""
        self._reaching = (self.raft.role, self.raft.leader_id)
        self.net.set_peers(self.peers.wanted())

    def _set_priority(self) -> None:
        """Voters first: a learner runs LEARNER_NICE steps nicer, so when a
        hundred agents share two cores the few voters -- whose lateness can
        cost an election -- get the CPU first.  A promoted learner asks for
        its priority back as soon as it appends its promotion.  Lowering a
        process's nice needs CAP_SYS_NICE or RLIMIT_NICE, and is refused to
        most users; its session's (autogroup) nice may go back to 0 without
        either, and between sessions -- each node leads its own -- that is
        the nice that counts.  So each is asked for on its own, and a
        refusal is logged, not a reason to leave the other as it was."""
        if not self._owns_process:
            return
        want = self._wanted_nice()
        if want != self._nice:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, want)
                self._nice = want
            except OSError as exc:
                log.warning("cannot change this node's CPU priority to nice %d: %s", want, exc)
        self._set_session_priority(want)

    def _wanted_nice(self) -> int:
        return self._base_nice if self.raft.is_voter or not self.raft.config.voters else \
            min(19, self._base_nice + LEARNER_NICE)

    def _set_session_priority(self, want: int) -> None:
        if want != self._session_nice and set_session_nice(want):
            self._session_nice = want  # else the kernel asked us to try again later: the ticker does

    def _leave_formation(self, peer: int) -> None:
        """leave_on_failure: a follower found silent leaves the formation."""
        swarm = self.machine.swarm
        formation = [a for a in swarm.formation if a != peer and a not in self.telemetry.silent]
        if peer in swarm.formation and formation:
            try:
                self.raft.propose(formation_command(formation))
            except NotLeader:
                return
            self._schedule()

    # --- the end --------------------------------------------------------------------

    async def shutdown(self, exit_code: int, reason: str = "") -> None:
        """Stop: the node's last words (its `stop` row), then `close`."""
        self.telemetry.stopping(exit_code, reason)
        await self.close()

    async def close(self) -> None:
        """Release what the node holds -- its connections, its files, its
        storage's lock -- and say nothing: alone, this is how a node run in
        a test's process ends when the test crashes it (cluster/testbed/
        inprocess.py), as a killed process ends with what its kernel closes."""
        await self.inputs.close()
        await self.net.close()
        try:
            self.storage.close()
        except StorageError as exc:
            log.error("closing storage: %s", exc)
        self.machine.close()
        self.telemetry.close()


def set_session_nice(nice: int) -> bool:
    """Give this node's session the CPU priority `nice`, as far as Linux's
    autogroup scheduling goes (/proc/sys/kernel/sched_autogroup_enabled, on
    by default in most distributions): the scheduler shares the CPU between
    sessions first, and a process's own nice weighs only against the other
    processes of its session.  Every node the supervisor starts leads a
    session of its own (cluster/supervisor/launch.py, cluster/supervisor/zygote.py), so a
    learner's nice alone changed nothing: 95 learners each weighed as much
    as a voter.  Only a session leader does this -- a node started by hand
    from a shell would otherwise lower the whole shell's priority.  Without
    autogroup (no file) there is nothing to do.  Any value from 0 up needs
    no privilege (a negative one needs CAP_SYS_NICE: refused, logged), but
    without CAP_SYS_ADMIN the kernel takes one change a tenth of a second,
    system-wide, and asks for the others again (EAGAIN).  Returns False only
    then: the caller tries again later."""
    if os.getsid(0) != os.getpid():
        return True
    try:
        AUTOGROUP.write_text(f"{nice}\n")
    except FileNotFoundError:
        return True
    except BlockingIOError:
        return False
    except OSError as exc:
        log.warning("cannot change this node's session CPU priority to nice %d: %s", nice, exc)
    return True
