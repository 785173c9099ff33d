"""Frame pacing: when the next frame is proposed.

A leader whose term has begun (`RaftNode.term_started`) first proposes the
swarm's `init` (every member is an agent, learners too), then one frame
per `dt`: under leader control the whole step (the paper's scenarios A-D),
under agent control the close of the frame with the inputs that arrived.
It proposes the next frame only once the last one is applied (or a second
has passed), and catches up at most one period when it fell behind.  The
frame counter is part of the replicated state, so frames mean the same
thing on every node and across leader changes.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable

from rafting.agent.inputs import InputForwarder
from rafting.agent.machine import FormationMachine
from rafting.agent.telemetry import Telemetry
from rafting.aio import wait_set
from rafting.formation import LawError, init_command
from rafting.raft import ConfigChangeRefused, NotLeader, RaftNode, Role
from rafting.settings import Settings

log = logging.getLogger(__name__)

PROPOSAL_WAIT_S = 1.0  # the leader proposes the next frame once its last is applied, or after this


class FramePacer:
    def __init__(self, node_id: int, settings: Settings, raft: RaftNode, machine: FormationMachine,
                 inputs: InputForwarder, telemetry: Telemetry, process: Callable[[], None]) -> None:
        self.id = node_id
        self._settings = settings
        self._raft = raft
        self._machine = machine
        self._inputs = inputs
        self._telemetry = telemetry
        self._process = process
        self.wake = asyncio.Event()  # a frame was applied, or we became leader
        self._proposed_frame = -1
        self._proposed_at = 0.0
        self._frame_started = 0.0
        self._init_proposed_term = -1
        self._law_error_at: tuple[int, int] | None = None
        self._framed = False  # this process has applied a frame

    async def run(self) -> None:
        """The leader sleeps until the next frame is due, or until the frame
        it proposed is applied (frame_written wakes it: the next may be due at
        once); before its term has begun it looks ten times a period.  The
        others sleep until woken (see frame_written; the node wakes us when
        we become leader): under agent control an agent sends its own input
        once a frame is applied, and looks again every half period (a
        forwarded input that failed is sent again); under leader control a
        follower has nothing to do at all, so it sleeps without a timeout --
        on a learner of a large swarm, twenty wake-ups a second for nothing
        were a good share of its CPU."""
        period = self._settings.formation.dt
        while True:
            if self._raft.role is Role.LEADER:
                await wait_set(self.wake, self._until_due(period))
                self.wake.clear()
            elif self._settings.formation.control == "agents":
                await wait_set(self.wake, period / 2)
                self.wake.clear()
            else:
                await self.wake.wait()
                self.wake.clear()
            try:
                self.drive(period)
            except (NotLeader, ConfigChangeRefused):
                pass
            self._process()

    def drive(self, period: float) -> None:
        raft, swarm, now = self._raft, self._machine.swarm, time.monotonic()
        limit = self._settings.cluster.frames
        if self._sends_input():
            self._inputs.send_own_input()
        if not raft.term_started:
            return  # only a leader whose term has begun (its no-op committed) drives
        if not swarm.initialized:
            if self._init_proposed_term != raft.term:
                self._init_proposed_term = raft.term
                law = swarm.law_fingerprint
                if law is None:  # a user's law this node cannot load: it sets no swarm up
                    log.error("not proposing init: law %s cannot be loaded here", swarm.settings.law)
                    return
                agents = sorted(raft.config.members)  # learners are agents too
                raft.propose(init_command(agents, settings=swarm.settings, law=law))
            return
        if limit and swarm.frame >= limit:
            return
        waiting = self._proposed_frame > swarm.frame and now - self._proposed_at < PROPOSAL_WAIT_S
        if waiting or now - self._frame_started < period:
            return
        self._frame_started = now if now - self._frame_started > 2 * period else self._frame_started + period
        try:
            command = swarm.next_step_command() if swarm.settings.control == "leader" else swarm.next_close_command()
        except LawError as exc:
            # The same error on every node (the law ran on committed state): the swarm holds.
            self._law_failed(exc)
            return
        raft.propose(command)
        self._proposed_frame, self._proposed_at = swarm.frame + 1, now

    def _law_failed(self, exc: LawError) -> None:
        swarm = self._machine.swarm
        if self._law_error_at != (swarm.frame, swarm.epoch):  # once per frame it holds at
            self._law_error_at = (swarm.frame, swarm.epoch)
            log.error("%s (epoch %d); the swarm holds at frame %d", exc, swarm.epoch, swarm.frame)
            self._telemetry.event("law error", str(exc))

    def _until_due(self, period: float) -> float:
        """How long the leader may sleep, a period at most: a tenth of one
        while its term has not begun or the swarm is not initialised (the
        start, or a new leader); while its last frame waits to be applied,
        until that wait would time out (PROPOSAL_WAIT_S) -- frame_written wakes
        it first; else until the next frame is due."""
        raft, swarm, now = self._raft, self._machine.swarm, time.monotonic()
        if not raft.term_started or not swarm.initialized:
            return period / 10
        if self._proposed_frame > swarm.frame:
            return min(period, max(0.0, self._proposed_at + PROPOSAL_WAIT_S - now))
        return min(period, max(0.0, self._frame_started + period - now))

    def _sends_input(self) -> bool:
        """Agent control: this node's agent sends its own input each frame."""
        swarm = self._machine.swarm
        return self._settings.formation.control == "agents" and swarm.initialized and self.id in swarm.agents

    def frame_written(self, frame: int) -> None:
        """The state machine applied (and wrote) `frame`.  The first frame
        this process applies and the run's last are rows: they time the
        run's framing rate (cluster/record/summary.py)."""
        if not self._framed:
            self._framed = True
            self._telemetry.framed("first-frame")
        limit = self._settings.cluster.frames
        if limit and frame == limit:
            self._telemetry.framed("last-frame")
        if self._settings.formation.control == "agents":
            self.wake.set()  # our input for the next frame is due
        if self._proposed_frame == frame and self._raft.role is Role.LEADER:
            self._telemetry.frame_latency(time.monotonic() - self._proposed_at)
            self.wake.set()  # the next frame may be due already
