"""What the supervisor sees: every node's process and status, who leads, the
frame the swarm is at, and the live status line.

Two beats, so that watching a hundred nodes costs the supervisor little and
the leader less:

- the poller (`_poller`, a task of its own) asks the leader for its status
  about once a frame (`POLL_S`; every `POLL_SOON_S` while a scheduled action
  or the run's end is a frame or two away, so an action fires at its frame),
  and the others in turn, each every `POLL_OTHERS_S`.  One request is in
  flight per node at a time (the admin protocol answers in order on one
  connection): a node that has not answered within `ANSWER_S` is taken for
  silent, but its answer may still come on the same connection -- a busy
  leader is not re-dialled every time it is slow -- until `GIVE_UP_S`.
- the main loop (cluster/supervisor/supervisor.py) notices every process exit -- its
  own kills and anybody's `kill -9` -- and records it, runs the schedule and
  the VoterKeeper on what the poller learnt.  It wakes on a new status, on an
  exit the zygote reports (cluster/supervisor/zygote.py), or every `TICK_S` (the exits
  of nodes started as plain subprocesses).

`Watch` is the part of cluster/supervisor/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from cluster.status import abstaining_majority, abstention_warning
from rafting.net import AdminClient, NetError, admin_request

if TYPE_CHECKING:
    from cluster.actions import Action
    from cluster.supervisor.netns import Network
    from cluster.rundir import RunDir
    from rafting.settings import Settings

log = logging.getLogger(__name__)

POLL_S = 0.1
"""The leader's status, about once a frame (dt = 0.1 s by default; once a dt
if dt is shorter): its answer says which frame the swarm is at."""
POLL_SOON_S = 0.02
"""... and this often while a scheduled action or the run's end is due within
SOON_FRAMES frames, so that it happens at its frame."""
SOON_FRAMES = 2
POLL_OTHERS_S = 5.0
"""Each of the other nodes, in turn (what they say matters for finding a new
leader, which the voters are asked for as soon as none is known, and for
their last word, which is asked for at the end anyway)."""
ANSWER_S = 0.5
"""A node whose answer takes longer is taken for silent (its status is
forgotten, so a paused leader is no longer believed to lead)."""
GIVE_UP_S = 5.0
"""A request unanswered this long: the connection is closed, dialled anew
at the next poll."""
TICK_S = 0.05
"""The main loop's beat when nothing wakes it sooner."""
LAST_WORD_S = 2.0
"""How long each node may take for its last status at the end."""


@dataclass
class NodeProc:
    id: int
    proc: Any = None  # subprocess.Popen, or the zygote's child (cluster/supervisor/zygote.py)
    status: dict = field(default_factory=dict)
    client: AdminClient | None = None
    stopped: bool = False  # we stopped it on purpose (leave / down)
    signalled: bool = False  # we sent it a signal that ends it (a kill that is a fault we made)
    paused: bool = False  # we sent it SIGSTOP (and no SIGCONT since)
    left: bool = False  # it left the cluster: gone for good (`join` brings a new node)
    member_since: int = 0  # the log index of the configuration that made it a member (1: a founder), 0: unknown
    join_config: int = 0  # the index of a join's last configuration entry for it (add_learner, promote)
    asking: asyncio.Task | None = None  # the status request in flight on `client`, if any
    asked_at: float = 0.0  # when it was sent
    # The fault state on loopback (cluster/supervisor/faults.py): the peers whose traffic this process
    # drops, as its last answer said (None: unknown), and the request telling it, if in flight.
    blocked: frozenset[int] | None = frozenset()
    reaching: asyncio.Task | None = None
    reach_error: str = ""  # why it did not take the last one
    reach_retry_at: float = 0.0
    # The links it shapes by (cluster/supervisor/links.py): the table its last answer said it holds
    # (None: unknown), and the request telling it, if in flight.
    links: Any = None
    linking: asyncio.Task | None = None
    links_retry_at: float = 0.0

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Watch:
    """Polling, exits and the status line (mixed into Supervisor, whose
    __init__ sets the attributes named here)."""

    settings: Settings
    run_dir: RunDir
    token: str
    network: Network | None
    nodes: dict[int, NodeProc]
    schedule: list[Action]
    frames: int
    leader: int | None
    last_leader: int | None
    term: int
    frame: int
    max_error: float | None
    live: bool
    _round: int
    _others_at: float  # when the others' turn was last counted (0: never)
    _others_owed: float  # how many of the others are owed a request
    _others_next: int  # where their turn goes on
    _last_line: float
    _voters: set[int]
    _blocked_by: tuple[int, ...]  # the abstaining majority of the voters while no leader is known, if any
    _wake: asyncio.Event  # set when there is something new to look at
    _fresh: bool  # a poll round ended since the main loop last looked
    last_killed: int | None  # the node a kill took last (`last-killed`)
    _record: Callable[..., Any]  # Supervisor's
    _spawn: Callable[..., asyncio.Task]  # Supervisor's

    def _notice_exits(self) -> None:
        for node in self.nodes.values():
            proc = node.proc
            if proc is not None and proc.poll() is not None and not getattr(proc, "noticed", False):
                proc.noticed = True
                code = proc.returncode
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
                how += " (stopped by the supervisor)" if node.stopped else ""
                reason = self.run_dir.stop_reason(node.id) if code > 0 else None
                how += f": {reason}" if reason else ""  # what the node said of it (a full disk)
                if code < 0 and not (node.stopped or node.signalled):
                    # A signal nobody here sent: a chaos script's kill -9 -- a
                    # fault like the ones we make, counted as one (summary's
                    # failovers, the figures' x, check).  A node that exits by
                    # itself is no fault of anyone's: its exit row says so.
                    self._record("simulate failure", node.id, f"{how}, not by the supervisor")
                    self.last_killed = node.id
                self._record("exit", node.id, how)
                node.status = {}
                if self.leader == node.id:
                    # A dead node leads nothing: until a poll round finds the
                    # next leader, "leader" names no one (a transfer or kill of
                    # "leader" is refused as such, not sent to the dead node),
                    # and every node is asked next round.
                    self.leader = None

    # --- polling -------------------------------------------------------------------------------

    def _poll_period(self) -> float:
        due = [self.schedule[0].frame or 0] if self.schedule else []
        if self.frames:
            due.append(self.frames)
        if due and min(due) - self.frame <= SOON_FRAMES:
            return POLL_SOON_S
        return min(POLL_S, self.settings.formation.dt)

    async def _poller(self) -> None:
        """Poll rounds, one every `_poll_period()`, until cancelled."""
        while True:
            began = time.monotonic()
            await self._poll()
            self._fresh = True
            self._wake.set()
            await asyncio.sleep(max(0.0, began + self._poll_period() - time.monotonic()))

    async def _poll(self) -> None:
        """One round: the leader (it says which frame the swarm is at); the
        others in turn, each every POLL_OTHERS_S; the voters while no leader
        is known, and everyone every tenth round then.  The round waits (up
        to ANSWER_S) for the leader's answer only, or while none is known
        for everyone's it asked; the others' answers land when they come."""
        self._round += 1
        now = time.monotonic()
        running = [node for node in self.nodes.values() if node.running]
        if self.leader is None:
            chosen = running if self._round % 10 == 0 or len(running) <= 10 else \
                [n for n in running if n.id in self._voters]
            awaited = chosen
        else:
            awaited = [n for n in running if n.id == self.leader]
            chosen = awaited + self._others_in_turn([n for n in running if n.id != self.leader], now)
        for node in chosen:
            self._ask(node, now)
        pending = [n.asking for n in awaited if n.asking is not None and not n.asking.done()]
        if pending:
            await asyncio.wait(pending, timeout=ANSWER_S)
        now = time.monotonic()
        for node in chosen:
            if node.asking is not None and not node.asking.done() and now - node.asked_at >= ANSWER_S:
                node.status = {}  # silent for now; its answer may still come
        self._learn_leader()

    def _others_in_turn(self, others: list[NodeProc], now: float) -> list[NodeProc]:
        """The next of `others` in turn, as many as are owed for each to be
        asked every POLL_OTHERS_S."""
        if not others:
            return []
        owed = self._others_owed + len(others) * (now - (self._others_at or now)) / POLL_OTHERS_S
        self._others_at = now
        share = min(len(others), int(owed))
        self._others_owed = min(owed - share, float(len(others)))
        start = self._others_next % len(others)
        self._others_next = start + share
        return (others[start:] + others[:start])[:share]

    def _ask(self, node: NodeProc, now: float) -> None:
        """A status request to `node`, unless one is still in flight."""
        if node.asking is not None and not node.asking.done():
            return
        node.asked_at = now
        node.asking = self._spawn(self._status(node))

    async def _status(self, node: NodeProc) -> None:
        try:
            if node.client is None:
                node.client = AdminClient(self._addr(node.id), self.settings.cluster.cluster_id, self.token,
                                          timeout=GIVE_UP_S)
            node.status = await node.client.request({"op": "status"})
        except Exception:  # noqa: BLE001 - not answering (the client closed its connection)
            node.status = {}
            if node.client is not None:
                client, node.client = node.client, None
                await client.close()

    def _learn_leader(self) -> None:
        leaders = [n.status for n in self.nodes.values() if n.status.get("role") == "leader"]
        if leaders:
            best = max(leaders, key=lambda st: st["term"])
            self.leader, self.term = best["id"], best["term"]
            self.last_leader = self.leader
            self._voters = set(best.get("voters", self._voters))
            self.frame = max(self.frame, best.get("frame", 0))
            self.max_error = best.get("max_error")
        else:
            self.leader = None  # look at everyone next round
        self._watch_abstention()

    def _watch_abstention(self) -> None:
        """Say it loudly, once each time it changes, when no leader is known
        and a majority of the voters abstain (cluster/status.py): in the
        supervisor's log, and on the live line while it lasts.  While no
        leader is known the voters are asked every round, so their answers
        are fresh."""
        statuses = [n.status for n in self.nodes.values() if n.status] if self.leader is None else []
        blocked = tuple(st["id"] for st in abstaining_majority(statuses))
        if blocked == self._blocked_by:
            return
        if blocked:
            log.warning("%s", abstention_warning(statuses))
        else:
            log.info("abstention no longer blocks elections (nodes %s)", ", ".join(map(str, self._blocked_by)))
        self._blocked_by = blocked

    async def _last_words(self) -> None:
        """Every running node's status at the end (its status.json: the
        leader's carries the run's commit latency), each on a connection of
        its own; a node that does not answer keeps the status it last gave."""

        async def last_word(node: NodeProc) -> None:
            try:
                node.status = await admin_request(self._addr(node.id), self.settings.cluster.cluster_id,
                                                  self.token, {"op": "status"}, timeout=LAST_WORD_S)
            except (NetError, OSError) as exc:
                log.info("node %d gave no last status: %s", node.id, exc)

        await asyncio.gather(*(last_word(n) for n in self.nodes.values() if n.running))

    async def _run_ends(self, leaders: list[NodeProc]) -> None:
        """Tell the leaders the run ends, before the followers are stopped:
        a follower silent from then on was stopped, not failed, and a
        leader told so names no `failure` (rafting/agent/silence.py).  One
        that is not told names them: a row too many, never one too few."""

        async def tell(node: NodeProc) -> None:
            try:
                await admin_request(self._addr(node.id), self.settings.cluster.cluster_id, self.token,
                                    {"op": "ending"}, timeout=LAST_WORD_S)
            except (NetError, OSError) as exc:
                log.info("node %d was not told that the run ends: %s", node.id, exc)

        await asyncio.gather(*(tell(n) for n in leaders if n.running))

    def _addr(self, node_id: int) -> tuple[str, int]:
        if self.network is not None:
            return self.network.address(node_id)
        return self.addresses.address(node_id)

    # --- the live line -------------------------------------------------------------------------

    def _print_status(self) -> None:
        if not self.live:
            return
        now = time.monotonic()
        tty = sys.stdout.isatty()
        if now - self._last_line < (0.1 if tty else 2.0):
            return
        self._last_line = now
        err = "-" if self.max_error is None else f"{self.max_error:.4f}"
        members = [n for n in self.nodes.values() if not n.left]  # a node that left is not counted
        up = sum(1 for n in members if n.running)
        line = (f"leader {self.leader if self.leader is not None else '-'}  term {self.term}  "
                f"frame {self.frame}  max error {err}  nodes up {up}/{len(members)}")
        if self._blocked_by:  # see _watch_abstention
            line += f"  ABSTAINING: {', '.join(map(str, self._blocked_by))} (see status)"
        print(f"\r{line:<78}" if tty else line, end="" if tty else "\n", flush=True)
