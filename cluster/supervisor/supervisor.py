"""The supervisor: starts the agent processes, watches them, and injects faults.

It runs in the foreground of `rafting-cluster up` / `run` (or detached). One
asyncio loop polls the nodes' status over the admin protocol (the leader about
once a frame, the others in turn), notices every process exit (its own kills
and anybody's `kill -9`) and records it, carries out a scenario's schedule
when the committed frame reaches each action's frame, and answers the other shells' verbs on a UNIX socket in the run
directory (`control.sock`: one JSON request per line, one JSON answer).

Faults are injected from outside, as a user would: signals to processes,
and partitions through the nodes' admin port -- or, with `--netns`, through
the network itself: links taken down or moved (cluster/supervisor/netns.py).  Joins
and leaves are real Raft membership changes: a new process starts outside
the cluster, the leader adds it as a learner, promotes it once it has
caught up, and only then puts it into the formation.

The nodes die with the supervisor: each watches that the supervisor is still
its parent (`--exit-with-parent`) and stops within a quarter second when it
is not, and on Linux the kernel kills it when its parent goes (even a node
paused by SIGSTOP, which watches nothing), so a SIGKILLed supervisor leaves
no orphans behind.

The Supervisor lives in four rooms: this one (its life, the processes it
starts, the schedule, the control socket), cluster/supervisor/watch.py (polling the
nodes, noticing exits, the live line), cluster/supervisor/faults.py (resolving a target
and injecting a fault, the --netns network) and cluster/supervisor/membership.py (joins
and leaves through the leader, with cluster/supervisor/voters.py's VoterKeeper).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import sys
import time

from cluster.supervisor import netns

from cluster.supervisor import outcome
from cluster.actions import Action, ActionError, NotMade
from cluster.supervisor.faults import Faults
from cluster.supervisor.launch import LaunchError, block_option, check_ports, start_node
from cluster.supervisor.links import Links
from cluster.supervisor.membership import Membership
from cluster.process import send_signal
from cluster.supervisor.reach import Reach
from cluster.rundir import RunDir
from cluster.supervisor.voters import VoterKeeper
from cluster.supervisor.watch import TICK_S, NodeProc, Watch
from cluster.supervisor.zygote import Zygote
from cluster.web import rows as web_rows
from rafting.addresses import AddressBook
from rafting.aio import wait_set
from rafting.records import EventLog
from rafting.settings import Settings

log = logging.getLogger(__name__)

REFUSED_UNDONE = {"kill", "pause", "resume", "restart", "transfer", "leave"}
"""The verbs whose `perform` refuses before it does anything (it resolves
and checks the target first), so that its refusal is a NotMade; a join or
a partition may fail half-way through."""
ZYGOTE_MIN_AGENTS = 10  # from this many agents on, nodes are forked from a pre-imported parent

__all__ = ["NodeProc", "Supervisor"]


class Supervisor(Watch, Faults, Membership, Links):
    def __init__(self, run: RunDir, settings: Settings, schedule: list[Action] = (), *,
                 frames: int = 0, duration: float = 0.0, live: bool = True) -> None:
        self.run_dir = run
        self.settings = settings
        self.addresses = AddressBook.of(settings)  # read once: the cluster file, if any
        self.schedule = sorted((a for a in schedule if a.at_s is None), key=lambda a: a.frame or 0)
        self.timed = sorted((a for a in schedule if a.at_s is not None), key=lambda a: a.at_s)  # links at_s
        self.frames = frames or settings.cluster.frames
        self.duration = duration
        self.live = live
        self.token = run.token()
        self.nodes: dict[int, NodeProc] = {}
        self.events = EventLog(run.events_file)
        self.started = time.monotonic()
        self.stop_requested = asyncio.Event()
        self.signalled: int | None = None  # the signal that stopped the run (SIGINT: Ctrl-C), if any
        self.leader: int | None = None
        self.last_leader: int | None = None  # kept while a round finds no leader (a busy one misses its poll)
        self.term = 0
        self.frame = 0
        self.max_error: float | None = None
        self.last_killed: int | None = None
        self.errors: list[str] = []
        self._tasks: set[asyncio.Task] = set()
        self._last_line = 0.0
        self._round = 0
        self._others_at, self._others_owed, self._others_next = 0.0, 0.0, 0
        self._wake = asyncio.Event()  # a new status, an exit, a stop: the main loop looks at once
        self._fresh = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.keeper = VoterKeeper.for_settings(settings)
        self.zygote: Zygote | None = None
        # A few nodes start as fast from fresh interpreters; many share one import (cluster/supervisor/zygote.py).
        self.use_zygote = settings.cluster.agents >= ZYGOTE_MIN_AGENTS and not os.environ.get("RAFTING_NO_ZYGOTE")
        self._voters = set(range(settings.cluster.voting_set()))  # whom to ask while no leader is known
        self._blocked_by: tuple[int, ...] = ()  # voters whose abstention blocks elections (cluster/supervisor/watch.py)
        self.network: netns.Network | None = None  # --netns: every node on a "host" of its own
        self.reach = Reach()  # who hears whom: partition, isolate and heal replace it (cluster/supervisor/reach.py)
        self._reach_epoch = 0
        self.links = settings.links  # in force: `links` actions change it (cluster/supervisor/links.py)
        self._links_epoch = 0
        self._reaper = None

    # --- life ------------------------------------------------------------------------

    async def run(self) -> int:
        s = self.settings.cluster
        if not s.netns:
            check_ports(s.host, [s.base_port + i for i in range(s.agents)])
        self.run_dir.supervisor_pid_file.write_text(f"{os.getpid()}\n")
        server = await asyncio.start_unix_server(self._serve_control, path=str(self.run_dir.control_socket))
        web = None
        loop = self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)
        log.info("supervisor pid %d: starting %d agents on %s:%d.. in %s", os.getpid(), s.agents, s.host,
                 s.base_port, self.run_dir.path)
        self._record("up", None, f"{s.agents} agents, supervisor pid {os.getpid()}")  # start-up is timed from it
        try:
            if s.web:
                web = await self._serve_web()
            if s.netns:
                self._make_network()
            for node_id in range(s.agents):
                self._start(node_id)
            await self._main_loop()
        finally:
            server.close()
            if web is not None:
                await web.stop()
                self.run_dir.web_url_file.unlink(missing_ok=True)
            await self._stop_all()
            if self.zygote is not None:
                self.zygote.close()
            self._unmake_network()
            self.run_dir.control_socket.unlink(missing_ok=True)
            self.run_dir.supervisor_pid_file.unlink(missing_ok=True)
            self.events.close()
            if self.live and sys.stdout.isatty():
                print()
        return 0

    def _on_signal(self, sig: int) -> None:
        self.signalled = sig
        self._stop()

    def _stop(self) -> None:
        self.stop_requested.set()
        self._wake.set()

    def _exit_reported(self) -> None:
        """The zygote's reader thread saw a node exit (or the zygote itself):
        wake the main loop, from that thread."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._wake.set)

    async def _main_loop(self) -> None:
        """Woken by a poll round, an exit the zygote reports, a stop, or
        every TICK_S (cluster/supervisor/watch.py)."""
        poller = self._spawn(self._poller())
        while not self.stop_requested.is_set():
            self._wake.clear()
            if poller.done():
                poller.result()  # it failed: say why, and stop
                raise RuntimeError("the poller stopped")
            self._notice_exits()
            self._keep_reach()
            self._keep_links()
            if self._fresh:  # the leader's status is new: the voting set may need a change
                self._fresh = False
                self.keeper.step(self)
            self._run_schedule()
            self._print_status()
            if self.frames and self.frame >= self.frames:
                for action in self.schedule + self.timed:
                    self.errors.append(f"{action.describe()}: the run ended at frame {self.frame} first")
                break
            if self.duration and time.monotonic() - self.started >= self.duration:
                break
            await wait_set(self._wake, TICK_S)

    async def _stop_all(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        leader = self.nodes.get(self.last_leader) if self.last_leader is not None else None
        await self._run_ends([leader] if leader is not None else [])  # before the last words, which take a while
        await self._last_words()  # the leader's holds the run's commit latency
        for node in self.nodes.values():  # the last word of each node (its commit latency, say)
            if node.status:
                (self.run_dir.node_dir(node.id) / "status.json").write_text(json.dumps(node.status, indent=1))
        for node in self.nodes.values():
            if node.client is not None:
                await node.client.close()
        # The leader goes last: stopped first, it would leave the other voters
        # to elect a successor that only sees the end -- an election the run
        # never needed, counted in its summary.
        leaders = [n for n in self.nodes.values() if n is leader or (n.status or {}).get("role") == "leader"]
        await self._run_ends([n for n in leaders if n is not leader])
        deadline = time.monotonic() + 5.0
        for wave in ([n for n in self.nodes.values() if n not in leaders], leaders):
            for node in wave:
                if node.running:
                    node.stopped = True
                    send_signal(node.proc, signal.SIGCONT)  # a paused node cannot stop
                    send_signal(node.proc, signal.SIGTERM)
            while any(n.running for n in wave) and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        for node in self.nodes.values():
            if node.running:
                log.warning("node %d did not stop on SIGTERM; killing it", node.id)
                node.proc.kill()
                node.proc.wait()
        self._notice_exits()

    # --- processes ---------------------------------------------------------------------

    def _start(self, node_id: int, join: bool = False) -> NodeProc:
        # The previous process's end is recorded before the next one begins
        # (check reads a process without an exit row as one that hung).
        self._notice_exits()
        # The founders' configuration is the first log entry (rafting/agent/node.py).
        node = self.nodes.get(node_id) or NodeProc(node_id, member_since=int(node_id < self.settings.cluster.agents))
        if node.running:
            raise ActionError(f"node {node_id} is already running (pid {node.proc.pid})")
        if self.network is not None:  # a "host" of its own; one not in the cluster file is given its address
            try:
                self._place_in_network(node_id)  # (where the partition in force puts it)
            finally:
                self.network.save(self.run_dir.path)
            outsider = join or node_id >= self.settings.cluster.agents  # (--join decides an empty log only)
            node.proc = start_node(self.run_dir, node_id, join=outsider, address=self.network.address(node_id),
                                   prefix=self.network.exec_prefix(node_id), own_address=outsider)
        else:
            check_ports(self.settings.cluster.host, [self.settings.cluster.base_port + node_id])
            # Inside a partition it drops the other side's traffic from its first message.
            node.blocked = self.reach.blocked(node_id, set(self.nodes) | {node_id})
            node.reaching = None  # a request still in flight was for the process before
            node.proc = start_node(self.run_dir, node_id, join=join, address=self._addr(node_id),
                                   zygote=self._zygote(), extra=block_option(node.blocked))
        node.status, node.stopped, node.paused, node.signalled = {}, False, False, False
        node.links, node.linking = self.settings.links, None  # what it starts with: the run's cluster.toml
        self.nodes[node_id] = node
        self._wake_on_exit(node)
        return node

    def _wake_on_exit(self, node: NodeProc) -> None:
        """Wake the main loop the moment `node`'s process ends (a pidfd turns
        readable), so that its exit -- a failover's start, when nobody here
        killed it -- is stamped when it happened, not a poll round later.
        Where there is no pidfd (not Linux), the poll rounds notice it."""
        loop = self._loop
        try:
            fd = os.pidfd_open(node.proc.pid)
        except (AttributeError, OSError):
            return
        if loop is None or loop.is_closed():
            os.close(fd)
            return

        def ended() -> None:
            loop.remove_reader(fd)
            os.close(fd)
            self._notice_exits()
            self._wake.set()

        loop.add_reader(fd, ended)

    def _zygote(self):
        """The pre-imported parent that forks the nodes (cluster/supervisor/zygote.py);
        None (plain subprocesses) if it cannot be started or has died."""
        if self.zygote is not None and self.zygote.proc.poll() is not None:
            log.warning("the zygote exited (status %s); starting nodes as subprocesses", self.zygote.proc.returncode)
            self.zygote = None
        if self.zygote is None and self.use_zygote:
            self.use_zygote = False  # try once
            try:
                self.zygote = Zygote(self.run_dir.path, on_exit=self._exit_reported)
            except OSError as exc:
                log.warning("cannot start the zygote (%s); starting nodes as subprocesses", exc)
        return self.zygote


    def _record(self, kind: str, node: int | None, detail: str = "") -> None:
        host, port = self._addr(node) if node is not None else ("", 0)
        self.events.write(kind, self.frame, node, f"{host}:{port}" if node is not None else "", self.term, detail)
        log.info("frame %d: %s %s %s", self.frame, kind, "" if node is None else node, detail)

    # --- the schedule ----------------------------------------------------------------------

    def _run_schedule(self) -> None:
        elapsed = time.monotonic() - self.started
        while (self.schedule and self.frame >= (self.schedule[0].frame or 0)) or \
                (self.timed and elapsed >= (self.timed[0].at_s or 0)):
            due = self.schedule if self.schedule and self.frame >= (self.schedule[0].frame or 0) else self.timed
            action = due.pop(0)
            try:
                self.perform(action)
            except ActionError as exc:
                self.errors.append(f"{action.describe()}: {exc}")
                log.error("%s: %s", action.describe(), exc)

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    # --- the control socket and the web view ------------------------------------------------

    async def _serve_web(self):
        """The web view (cluster/web/) on 127.0.0.1:web, its URL printed and in RUN/web.url."""
        from cluster.web.live import LiveView
        from cluster.web.server import WebServer

        server = WebServer(LiveView(self.run_dir, self.answer), port=self.settings.cluster.web)
        try:
            url = await server.start()
        except OSError as exc:
            raise LaunchError(f"cannot serve the web view on port {server.port}: {exc}") from None
        server.write_url(self.run_dir.web_url_file)
        print(f"web view: {url}", flush=True)
        return server

    async def answer(self, request: dict) -> dict:
        """The answer to one control request, as the control socket gives
        it: the verbs' own outcome, or {"error", "made"} (the web view asks
        here, in the supervisor's own loop)."""
        try:
            answer = self._control(request)
            if asyncio.iscoroutine(answer):
                answer = await answer
        except NotMade as exc:
            answer = {"error": str(exc), "made": False}
        except (ValueError, ActionError, LaunchError) as exc:
            answer = {"error": str(exc)}
        return answer

    async def _serve_control(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    answer = await self.answer(json.loads(line))
                except ValueError as exc:
                    answer = {"error": f"not a JSON request: {exc}"}
                writer.write(json.dumps(answer).encode() + b"\n")
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    def _control(self, request: dict) -> dict:
        verb = request.get("verb")
        if verb == "down":
            self._stop()
            return {"ok": True, "done": "stopping"}
        if verb == "info":
            return {"ok": True, "pid": os.getpid(), "leader": self.leader, "term": self.term, "frame": self.frame,
                    "voters": sorted(self._voters),  # the latest leader's voting set (cluster/supervisor/watch.py)
                    "network": "netns " + self.network.prefix if self.network is not None else "loopback",
                    "nodes": {str(n.id): {"pid": n.proc.pid if n.proc else None, "running": n.running,
                                          "paused": n.paused, "left": n.left}
                              for n in self.nodes.values()}}
        if verb == "view":  # what the web view draws: no node is asked
            return self._view()
        action = Action.from_dict({k: v for k, v in request.items() if k not in ("verb", "wait")} | {"do": verb},
                                  "request")
        try:
            reply = {"ok": True} | self.perform(action)
        except (ActionError, LaunchError) as exc:
            if action.do not in REFUSED_UNDONE:
                raise
            raise NotMade(str(exc)) from None
        if not request.get("wait", True):
            reply.pop("_task", None)
            return reply
        return outcome.outcome(self, action, reply)  # answered once it happened (or not)

    def _view(self) -> dict:
        """The leader, term and frame, and a row of `status --json` per node
        as the polls last saw it (cluster/web/rows.py)."""
        leader = self.nodes.get(self.leader) if self.leader is not None else None
        rows = [web_rows.row(n.id, self._addr(n.id), n.proc.pid if n.proc else None, n.running, n.paused, n.left,
                             n.status, None if n.running else self.run_dir.stop_reason(n.id))
                for n in sorted(self.nodes.values(), key=lambda n: n.id)]
        return {"ok": True, "leader": self.leader, "term": self.term, "frame": self.frame,
                "voters": sorted(self._voters), "agents": (leader.status.get("agents") if leader else None) or [],
                "rows": rows}
