"""What a node tells of itself: `events.csv` (its roles and terms, the
peers it finds silent -- the paper's Table III `failure` and `recovery` --,
snapshots, lost tails, its own abstention from elections, partitions, and
what its core observed: votes, Pre-Vote rounds, rejected appends, discarded
entries -- raft_rows.py), the status the admin protocol answers (a leader's
with Figure 2's nextIndex and matchIndex per follower, `followers`), and the
commit latencies of the frames it led.

It also implements the driver's `ReadyEvents` (rafting/driver.py): what a
Ready carries that is worth a row.

A node also says why it stopped, when a failure stopped it: its last
`stop` row reads `exit code 4: disk full: No space left on device`, and its
status.json carries the reason (`stopped`, and `why`).  The disk that
failed may have no room for either: the row is an append (the file's last
block often has room), and status.json is written at start, so that a
status can later be written over its blocks in place (records.py
`write_whole_or_over`).  Whatever cannot be written is logged, never raised.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import statistics
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from rafting import abstention
from rafting.agent.machine import FormationMachine
from rafting.agent.raft_rows import RaftRows
from rafting.agent.peers import Peers
from rafting.agent.silence import SilenceWatch
from rafting.formation import Swarm
from rafting.raft import ClusterConfig, HardState, RaftNode, Role
from rafting.raft.observations import Observation, SteppedDown
from rafting.records import EventLog, RecordError, write_whole_or_over
from rafting.settings import Settings

log = logging.getLogger(__name__)

STATUS_FILE = "status.json"
SHORT_STATUS = ("id", "pid", "address", "role", "term", "leader", "commit", "applied", "frame", "exit_code",
                "stopped", "why")
"""What status.json keeps when a full disk leaves room for no more than the file written at start."""

DISK_ERRORS = {errno.ENOSPC: "disk full", errno.EDQUOT: "disk quota exceeded", errno.EIO: "disk I/O error",
               errno.EROFS: "disk read-only"}


class Changes(NamedTuple):
    """What `observe` saw change since it last looked."""

    leader: bool  # this node just became the leader
    config: bool  # the configuration changed


class Telemetry:
    def __init__(self, node_id: int, settings: Settings, data_dir: Path, raft: RaftNode,
                 machine: FormationMachine, peers: Peers, started: float) -> None:
        self.id = node_id
        self._settings = settings
        self._raft = raft
        self._machine = machine
        self._peers = peers
        self._dir = data_dir
        self.events = EventLog(data_dir / "events.csv")
        self.stop_reason = ""  # why a failure stops the node ("disk full: ..."), once one does
        self.on_record_error: Callable[[RecordError], None] = lambda exc: None  # the node stops (node.py)
        self.on_lead: Callable[[], None] = lambda: None  # a leadership begins: whom it reaches changes (node.py)
        self._started = started  # time.monotonic() when the process began
        self._silence = SilenceWatch(settings.raft.election_min_ms / 1000, settings.raft.election_max_ms / 1000)
        self.silent = self._silence.silent  # the peers named failed and not heard since
        self.peer_gone: Callable[[int], bool] = lambda peer: False  # its process is gone (node.py: the transport's)
        self._role: tuple[Role | None, int | None] = (None, None)
        self._led: int | None = None  # the term whose `leader` row is written, while this node may lead it
        self._config: ClusterConfig | None = None
        # The abstention (lost_tail_term, lost_tail_index) as last saved: a
        # Ready's hard state is compared with it, nothing else is.
        self._lost_tail = (raft.lost_tail_term, raft.lost_tail_index)
        self._latencies: deque[float] = deque(maxlen=10000)
        # The core's votes, rounds, rejections and truncations, rate-limited (raft_rows.py).
        self._raft_rows = RaftRows(lambda kind, detail, term: self.event(kind, detail, term=term))
        self._stopping = False
        self._stepped_down = ""  # why the core last stepped down from leading: the `stepdown` row's detail
        self._latency_cache: tuple[float, dict[str, Any]] = (0.0, {})

    def event(self, kind: str, detail: str = "", node: int | None = None, term: int | None = None) -> None:
        node = self.id if node is None else node
        host, port = self._peers.address_of(node)
        term = self._raft.term if term is None else term
        try:
            self.events.write(kind, self._machine.swarm.frame, node, f"{host}:{port}", term, detail)
        except RecordError as exc:
            # Wherever the row was due (a tick, an admin op): the disk is
            # failing, which stops the node as a failed log write does.
            log.error("%s (the %r row is lost)", exc, kind)
            self.on_record_error(exc)

    # --- the end ------------------------------------------------------------------

    def stopping(self, exit_code: int, reason: str = "") -> None:
        """The node's last words: its `stop` row, with the reason when a
        failure stopped it -- and then its status.json (module docstring)."""
        self.stop_reason = reason or self.stop_reason
        self._raft_rows.flush(everything=True)  # what was held back, before the node's last row
        self._stopping = True  # and no Raft row after it: the transport still steps messages while it closes
        self.event("stop", f"exit code {exit_code}" + (f": {reason}" if reason else ""))
        if reason:
            self.save_status(exit_code=exit_code)

    def save_status(self, **extra: Any) -> None:
        """status.json: this node's status now (written at start, and by a
        node a failure stops); logged, not raised, when it cannot be written."""
        status = self.status() | extra
        short = {k: status[k] for k in SHORT_STATUS if k in status}
        path = self._dir / STATUS_FILE
        try:
            how = write_whole_or_over(path, json.dumps(status, indent=1), json.dumps(short, indent=1))
        except OSError as exc:
            log.error("cannot write %s: %s", path, exc)
            return
        if how != "whole":
            log.warning("%s written over the old one in place%s: no room for a new file", path,
                        " (its main fields only)" if how == "short" else "")

    # --- what a Ready carries (rafting/driver.py ReadyEvents) ---------------------

    def leading(self, term: int) -> None:
        """A Ready sends a leader's messages of `term` (rafting/driver.py):
        its `leader` row, unless written already -- before they leave, so a
        leader that is killed, or deposed, before `observe` looks again is on
        record all the same (check judges one leader per term by these rows).
        Called for a leader's every Ready: one comparison when nothing is new."""
        if term != self._led:
            self._led = term
            self.event("leader", term=term)
            self.on_lead()  # the node reaches its learners before these messages leave

    def observed(self, observations: list[Observation]) -> None:
        """What the core saw (rafting/raft/observations.py), as rows (raft_rows.py)."""
        if self._stopping:
            return
        for obs in observations:
            if isinstance(obs, SteppedDown):
                self._stepped_down = obs.why
        self._raft_rows.observed(observations)

    def lost_tail(self, peer: int, believed: int, last: int) -> None:
        self.event("lost-tail", f"acknowledged index {believed} but holds only {last}; "
                   "replicating again from there", node=peer)

    def hard_state_saved(self, hs: HardState) -> None:
        """A Ready's hard state is durable: an abstention that ended (or
        began) with it is a row.  Called only for a Ready that carries a hard
        state, and compares two integers: nothing on the path of each message."""
        if hs.lost_tail_term == self._lost_tail[0]:
            return
        (term, index), self._lost_tail = self._lost_tail, (hs.lost_tail_term, hs.lost_tail_index)
        raft = self._raft
        if hs.lost_tail_term:  # storage sets it only at open (told by `abstaining`); any other way, told here
            self.abstaining()
            return
        detail = abstention.ended(term, index, raft.leader_id, raft.term)
        log.info("abstention %s", detail)
        self.event("abstain", detail)

    def abstaining(self) -> None:
        """The node abstains (it opened so): a row and a log line naming what
        it lost and what it waits for."""
        detail = abstention.describe(*self._lost_tail)
        log.warning("abstains from elections: %s", detail)
        self.event("abstain", detail)

    def forgot_lost_tail(self, by: str) -> str:
        """The operator ended the abstention (RaftNode.forget_lost_tail was
        just called): the row and the warning, which name the risk.  The
        hard state that follows is then no news."""
        detail = abstention.forgotten(*self._lost_tail, by=by)
        self._lost_tail = (0, 0)
        log.warning("abstention %s", detail)
        self.event("abstain", detail)
        return detail

    def restored(self, index: int) -> None:
        self.event("snapshot", f"installed from the leader at index {index}")

    def compacted(self, index: int) -> None:
        self.event("snapshot", f"compacted the log up to index {index}")

    def first_append(self) -> None:
        """We accepted a leader's AppendEntries for the first time."""
        self.event("first-append", f"{(time.monotonic() - self._started) * 1000:.1f} ms after start")

    def framed(self, which: str) -> None:
        """`first-frame` (the first this process applied) or `last-frame` (the run's last)."""
        self.event(which, f"{(time.monotonic() - self._started) * 1000:.1f} ms after start")

    # --- roles, terms and silent peers ------------------------------------------

    def heard_from(self, peer: int) -> None:
        self._silence.heard(peer, time.monotonic())

    def forget_silence(self) -> None:
        """We were stopped (SIGSTOP) or starved: our silence, not theirs."""
        self._silence.our_lateness(time.monotonic())

    def run_ending(self) -> None:
        """The supervisor stops the run: a follower that falls silent now was stopped, not failed."""
        self._silence.ending()

    def observe(self) -> Changes:
        self._raft_rows.flush()  # rows held back in a window that ended (one test when there are none)
        raft = self._raft
        leader = config = False
        role = (raft.role, raft.term)
        if role != self._role:
            if raft.role is not Role.LEADER:
                self._silence.lead_ended()
                if self._led is not None:
                    self.event("stepdown", self._stepped_down)  # also from a term it led without being seen to
                    self._stepped_down = ""
                    self._led = None
            if raft.role is Role.CANDIDATE:
                self.event("candidate")
            elif raft.role is Role.LEADER:
                if self._led != raft.term:  # else its Ready's messages told it already (`leading`)
                    self.event("leader")
                self._led = raft.term
                leader = True
                self._silence.lead_began(time.monotonic())
            self._role = role
        if raft.config is not self._config:  # the same object most of the time: no need to compare its sets
            if raft.config != self._config:
                if self._config is not None:
                    self.event("config", f"voters {sorted(raft.config.voters)} "
                               f"learners {sorted(raft.config.learners)}")
                config = True
            self._config = raft.config
        return Changes(leader, config)

    def watch_followers(self, on_failure: Callable[[int], None] | None = None) -> None:
        """As leader, name a peer found silent a `failure`, and its return a
        `recovery` (the paper's Table III; the rules: rafting/agent/silence.py)."""
        raft = self._raft
        if raft.role is not Role.LEADER:
            return
        for verdict in self._silence.judge(time.monotonic(), raft.config.members - {self.id}, raft.config.learners,
                                           self.peer_gone):
            self.event(verdict.kind, verdict.detail, node=verdict.peer)
            if verdict.kind == "failure" and on_failure is not None:
                on_failure(verdict.peer)

    # --- latency and status -------------------------------------------------------

    def frame_latency(self, seconds: float) -> None:
        """A frame this node proposed as leader was applied, `seconds` after."""
        self._latencies.append(seconds)

    def latency_summary(self) -> dict[str, Any]:
        """Percentiles of propose -> applied for the frames this node led;
        recomputed at most once a second, since status is polled often."""
        now = time.monotonic()
        if now - self._latency_cache[0] >= 1.0 or self._latency_cache[1].get("count", 0) == 0:
            ms = sorted(x * 1000 for x in self._latencies)
            summary: dict[str, Any] = {}
            if ms:
                def pick(q: float) -> float:
                    return ms[min(len(ms) - 1, int(len(ms) * q))]
                summary = {"count": len(ms), "p50": statistics.median(ms), "p90": pick(0.9), "p99": pick(0.99)}
            self._latency_cache = (now, summary)
        return self._latency_cache[1]

    def status(self, followers: bool = False) -> dict[str, Any]:
        """The node's status; with `followers`, a leader's nextIndex/matchIndex
        of each follower too (asked for by `rafting-cluster status`, not by the
        supervisor's poll of the leader ten times a second: at 200 agents it
        costs the leader about 0.24 ms to build and encode, 7 KB)."""
        raft, swarm = self._raft, self._machine.swarm
        status = raft.status()
        status.update(
            pid=os.getpid(), address=self._peers.address, frame=swarm.frame, initialized=swarm.initialized,
            formation=list(swarm.formation), agents=list(swarm.agents),
            max_error=_max_error(swarm),
            progress={str(p): pr.match for p, pr in raft.progress.items()},
            silent=sorted(self.silent), latency_ms=self.latency_summary(),
            snapshot_index=raft.log.snapshot_index,
            membership=_membership(raft.config, self.id), config_index=raft.log.config_index,
        )
        if followers:
            status["followers"] = {str(p): {"next": pr.next, "match": pr.match, "mode": pr.mode.value}
                                   for p, pr in raft.progress.items()}
        if raft.lost_tail_term:  # `status`'s why column shows it
            status["abstains"] = abstention.describe(raft.lost_tail_term, raft.lost_tail_index)
        if self.stop_reason:
            status.update(stopped=self.stop_reason, why=self.stop_reason)
        return status

    def close(self) -> None:
        self.events.close()


def failure_reason(exc: BaseException) -> str:
    """Why a failed write stops the node, in a few words: "disk full: No
    space left on device" when the OSError behind it (its cause, or that
    one's) is ENOSPC."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError) and seen.errno is not None:
            what = DISK_ERRORS.get(seen.errno, "storage failed")
            return f"{what}: {seen.strerror or os.strerror(seen.errno)}"
        seen = seen.__cause__ or seen.__context__
    return f"storage failed: {exc}"


def _membership(config: ClusterConfig, node_id: int) -> str:
    return "voter" if node_id in config.voters else "learner" if node_id in config.learners else "none"


def _max_error(swarm: Swarm) -> float | None:
    errors = [e for e in swarm.errors() if e == e]  # agents outside the formation have NaN
    return float(max(errors)) if errors else None
