"""The supervisor: starts the agent processes, watches them, and injects faults.

It runs in the foreground of `rafting-cluster up` / `run` (or detached). One
asyncio loop polls every node's status over the admin protocol, notices every
process exit (its own kills and anybody's `kill -9`) and records it, carries
out a scenario's schedule when the committed frame reaches each action's
frame, and answers the other shells' verbs on a UNIX socket in the run
directory (`control.sock`: one JSON request per line, one JSON answer).

Faults are injected from outside, as a user would: signals to processes,
and partitions through the nodes' admin port -- or, with `--netns`, through
the network itself: links taken down or moved (cluster/netns.py).  Joins
and leaves are real Raft membership changes: a new process starts outside
the cluster, the leader adds it as a learner, promotes it once it has
caught up, and only then puts it into the formation.

The nodes die with the supervisor: each watches that the supervisor is still
its parent (`--exit-with-parent`) and stops within a quarter second when it
is not, so a SIGKILLed supervisor leaves no orphans behind.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass, field

from cluster import netns
from cluster.actions import Action, ActionError
from cluster import outcome
from cluster.launch import LaunchError, check_ports, start_node
from cluster.rundir import RunDir
from cluster.voters import VoterKeeper
from cluster.zygote import Zygote
from rafting.aio import wait_set
from rafting.net import AdminClient
from rafting.records import EventLog
from rafting.settings import Settings

log = logging.getLogger(__name__)

POLL_S = 0.02
POLL_OTHERS_S = 1.0
ZYGOTE_MIN_AGENTS = 10  # from this many agents on, nodes are forked from a pre-imported parent


@dataclass
class NodeProc:
    id: int
    proc: object = None  # subprocess.Popen
    status: dict = field(default_factory=dict)
    client: AdminClient | None = None
    stopped: bool = False  # we stopped it on purpose (leave / down)
    paused: bool = False  # we sent it SIGSTOP (and no SIGCONT since)
    left: bool = False  # it left the cluster: gone for good (`join` brings a new node)

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    def __init__(self, run: RunDir, settings: Settings, schedule: list[Action] = (), *,
                 frames: int = 0, duration: float = 0.0, live: bool = True) -> None:
        self.run_dir = run
        self.settings = settings
        self.schedule = sorted(schedule, key=lambda a: a.frame or 0)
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
        self.keeper = VoterKeeper(settings.cluster.voters)
        self.zygote: Zygote | None = None
        # A few nodes start as fast from fresh interpreters; many share one import (cluster/zygote.py).
        self.use_zygote = settings.cluster.agents >= ZYGOTE_MIN_AGENTS and not os.environ.get("RAFTING_NO_ZYGOTE")
        self._voters = set(range(settings.cluster.voting_set()))  # whom to ask while no leader is known
        self.network: netns.Network | None = None  # --netns: every node on a "host" of its own
        self._reaper = None

    # --- life ------------------------------------------------------------------------

    async def run(self) -> int:
        s = self.settings.cluster
        if not s.netns:
            check_ports(s.host, [s.base_port + i for i in range(s.agents)])
        self.run_dir.supervisor_pid_file.write_text(f"{os.getpid()}\n")
        server = await asyncio.start_unix_server(self._serve_control, path=str(self.run_dir.control_socket))
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)
        log.info("supervisor pid %d: starting %d agents on %s:%d.. in %s", os.getpid(), s.agents, s.host,
                 s.base_port, self.run_dir.path)
        try:
            if s.netns:
                self._make_network()
            for node_id in range(s.agents):
                self._start(node_id)
            await self._main_loop()
        finally:
            server.close()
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
        self.stop_requested.set()

    async def _main_loop(self) -> None:
        while not self.stop_requested.is_set():
            await self._poll()
            self._notice_exits()
            self.keeper.step(self)
            self._run_schedule()
            self._print_status()
            if self.frames and self.frame >= self.frames:
                for action in self.schedule:
                    self.errors.append(f"{action.describe()}: the run ended at frame {self.frame} first")
                break
            if self.duration and time.monotonic() - self.started >= self.duration:
                break
            await wait_set(self.stop_requested, POLL_S)

    async def _stop_all(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        leader = self.nodes.get(self.last_leader) if self.last_leader is not None else None
        if leader is not None and leader.running and not leader.status:
            await self._status(leader, timeout=2.0)  # its last word holds the run's commit latency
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
        deadline = time.monotonic() + 5.0
        for wave in ([n for n in self.nodes.values() if n not in leaders], leaders):
            for node in wave:
                if node.running:
                    node.stopped = True
                    _signal(node.proc, signal.SIGCONT)  # a paused node cannot stop
                    _signal(node.proc, signal.SIGTERM)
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
        node = self.nodes.get(node_id) or NodeProc(node_id)
        if node.running:
            raise ActionError(f"node {node_id} is already running (pid {node.proc.pid})")
        if self.network is not None:  # a "host" of its own; one not in the cluster file is given its address
            self.network.add_node(node_id)
            self.network.save(self.run_dir.path)
            outsider = join or node_id >= self.settings.cluster.agents  # (--join decides an empty log only)
            node.proc = start_node(self.run_dir, node_id, join=outsider, address=self.network.address(node_id),
                                   prefix=self.network.exec_prefix(node_id), own_address=outsider)
        else:
            check_ports(self.settings.cluster.host, [self.settings.cluster.base_port + node_id])
            node.proc = start_node(self.run_dir, node_id, join=join, address=self._addr(node_id),
                                   zygote=self._zygote())
        node.status, node.stopped, node.paused = {}, False, False
        self.nodes[node_id] = node
        return node

    def _zygote(self):
        """The pre-imported parent that forks the nodes (cluster/zygote.py);
        None (plain subprocesses) if it cannot be started or has died."""
        if self.zygote is not None and self.zygote.proc.poll() is not None:
            log.warning("the zygote exited (status %s); starting nodes as subprocesses", self.zygote.proc.returncode)
            self.zygote = None
        if self.zygote is None and self.use_zygote:
            self.use_zygote = False  # try once
            try:
                self.zygote = Zygote(self.run_dir.path)
            except OSError as exc:
                log.warning("cannot start the zygote (%s); starting nodes as subprocesses", exc)
        return self.zygote

    def _notice_exits(self) -> None:
        for node in self.nodes.values():
            proc = node.proc
            if proc is not None and proc.poll() is not None and not getattr(proc, "noticed", False):
                proc.noticed = True
                code = proc.returncode
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
                how += " (stopped by the supervisor)" if node.stopped else ""
                self._record("exit", node.id, how)
                node.status = {}

    # --- watching --------------------------------------------------------------------------

    async def _poll(self) -> None:
        """The leader every round (it says which frame the swarm is at); the
        others in turn, each every POLL_OTHERS_S (a hundred status requests
        every 200 ms cost a core's share the nodes need); everyone every
        tenth round while no leader is known."""
        self._round += 1
        running = [node for node in self.nodes.values() if node.running]
        if self.leader is None:
            chosen = running if self._round % 10 == 0 or len(running) <= 10 else \
                [n for n in running if n.id in self._voters]
        else:
            share = max(1, round(len(running) * POLL_S / POLL_OTHERS_S))
            others = [n for n in running if n.id != self.leader]
            start = (self._round * share) % len(others) if others else 0
            chosen = [n for n in running if n.id == self.leader] + (others[start:] + others[:start])[:share]
        await asyncio.gather(*(self._status(node) for node in chosen))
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

    async def _status(self, node: NodeProc, timeout: float = 0.5) -> None:
        try:
            if node.client is None:
                node.client = AdminClient(self._addr(node.id), self.settings.cluster.cluster_id, self.token,
                                          timeout=timeout)
            node.status = await node.client.request({"op": "status"})
        except Exception:
            node.status = {}
            if node.client is not None:
                client, node.client = node.client, None
                await client.close()

    def _addr(self, node_id: int) -> tuple[str, int]:
        if self.network is not None:
            return self.network.address(node_id)
        return self.settings.address(node_id)

    # --- the network of a --netns run (cluster/netns.py) ---------------------------------------

    def _make_network(self) -> None:
        network = netns.Network.load(self.run_dir.path)
        if network is None:
            raise LaunchError(f"--netns: no {netns.STATE_FILE} in {self.run_dir.path}; start with `up --netns`")
        self.network = network
        self._reaper = netns.start_reaper(self.run_dir.path, os.getpid())  # before anything exists to leak
        try:
            network.create([])
        finally:
            network.save(self.run_dir.path)

    def _unmake_network(self) -> None:
        if self.network is None:
            return
        for problem in netns.cleanup(self.run_dir.path):
            self.errors.append(f"netns: {problem}")
            log.error("netns: %s", problem)
        if self._reaper is not None and self._reaper.poll() is None:
            self._reaper.terminate()
            self._reaper.wait()
        (self.run_dir.path / netns.REAPER_PID_FILE).unlink(missing_ok=True)

    def _network_fault(self, action: Action) -> dict:
        """partition / isolate / heal: links moved or taken down (--netns),
        else the nodes asked to drop each other's messages (in-process)."""
        do, network = action.do, self.network
        if do == "isolate":
            node_id = self.resolve(action.node)
            if network is not None:
                detail = network.isolate(node_id)
            else:
                for other in self.nodes:
                    peers = sorted(set(self.nodes) - {node_id}) if other == node_id else [node_id]
                    self._spawn(self._admin(other, {"op": "partition", "peers": peers}))
                detail = f"in-process: node {node_id} and the others drop each other's messages"
            self._record("partition", node_id, f"node {node_id} isolated; {detail}")
            return {"done": f"isolated {node_id} ({detail})", "node": node_id}
        if do == "heal":
            if network is not None:
                detail = network.heal()
            else:
                self._spawn(self._admin_all({"op": "heal"}))
                detail = "in-process: the nodes stop dropping messages"
            self._record("heal", None, detail)
            return {"done": f"healed ({detail})", "node": None}
        group = set(action.group)
        others = set(self.nodes) - group
        if network is not None:
            detail = network.partition([sorted(group), sorted(others)])
        else:
            for node_id in self.nodes:
                peers = sorted(others if node_id in group else group)
                self._spawn(self._admin(node_id, {"op": "partition", "peers": peers}))
            detail = "in-process: the nodes drop messages across the cut"
        self._record("partition", None, f"{sorted(group)} cut off from {sorted(others)}; {detail}")
        return {"done": f"partitioned {sorted(group)} | {sorted(others)} ({detail})", "node": None}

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
        print(f"\r{line:<78}" if tty else line, end="" if tty else "\n", flush=True)

    def _record(self, kind: str, node: int | None, detail: str = "") -> None:
        host, port = self._addr(node) if node is not None else ("", 0)
        self.events.write(kind, self.frame, node, f"{host}:{port}" if node is not None else "", self.term, detail)
        log.info("frame %d: %s %s %s", self.frame, kind, "" if node is None else node, detail)

    # --- the schedule ----------------------------------------------------------------------

    def _run_schedule(self) -> None:
        while self.schedule and self.frame >= (self.schedule[0].frame or 0):
            action = self.schedule.pop(0)
            try:
                self.perform(action)
            except ActionError as exc:
                self.errors.append(f"{action.describe()}: {exc}")
                log.error("%s: %s", action.describe(), exc)

    def resolve(self, target) -> int:
        live = sorted(n.id for n in self.nodes.values() if n.running and not n.stopped and not n.paused)
        if isinstance(target, int):
            if target not in self.nodes and target >= self.settings.cluster.agents:
                raise ActionError(f"no node {target} in this cluster")
            return target
        if target == "last-killed":
            if self.last_killed is None:
                raise ActionError("no node has been killed yet")
            return self.last_killed
        if self.leader is None:
            raise ActionError(f"no leader to resolve {target!r} against")
        if target == "leader":
            return self.leader
        if target == "follower":
            followers = [n for n in live if n != self.leader]
            if not followers:
                raise ActionError("no live follower")
            return followers[0]
        voters = sorted(set(self.nodes[self.leader].status.get("voters", live)) & set(live) | {self.leader})
        return voters[(voters.index(self.leader) + 1) % len(voters)]  # "next" live voter, round robin

    def perform(self, action: Action) -> dict:
        """Carry out one action now; says what was done, and to whom."""
        do = action.do
        if do == "join":
            joins = []
            for _ in range(action.count):
                new_id = max(self.nodes) + 1
                self._start(new_id, join=True)
                self._record("join", new_id, "process started outside the cluster")
                joins.append(self._spawn(self._join(new_id)))
            return {"done": f"joining {action.count} node(s)", "node": new_id, "_task": self._spawn(_first_error(joins))}
        if do in ("partition", "isolate", "heal"):
            try:
                return self._network_fault(action)
            except netns.NetnsError as exc:
                raise ActionError(str(exc)) from None
            finally:
                if self.network is not None:
                    self.network.save(self.run_dir.path)
        node_id = self.resolve(action.node)
        node = self.nodes.get(node_id)
        if node is not None and node.left:
            raise ActionError(f"node {node_id} left the cluster: a node that left is gone "
                              f"(`join` brings a new one)")
        if do == "restart":
            if node is not None and node.running:
                raise ActionError(f"node {node_id} is running; kill it first")
            self._start(node_id)
            self._record("simulate recovery", node_id, "restarted")
            return {"done": f"restarted {node_id}", "node": node_id}
        if node is None or not node.running:
            raise ActionError(f"node {node_id} is not running")
        if do in ("kill", "pause"):
            sig = signal.SIGSTOP if do == "pause" else getattr(signal, f"SIG{action.signal}")
            if sig == signal.SIGCONT:
                self._record("simulate recovery", node_id, "SIGCONT")
            elif sig == signal.SIGSTOP:
                node.paused = True
                self._record("simulate failure", node_id, "SIGSTOP")
            else:
                self._record("simulate failure", node_id, signal.Signals(sig).name)
            if sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGINT):
                self.last_killed = node_id
            node.paused = sig == signal.SIGSTOP or (node.paused and sig != signal.SIGCONT)
            _signal(node.proc, sig)
            return {"done": f"sent {signal.Signals(sig).name} to {node_id} (pid {node.proc.pid})", "node": node_id}
        if do == "resume":
            node.paused = False
            _signal(node.proc, signal.SIGCONT)
            self._record("simulate recovery", node_id, "SIGCONT")
            return {"done": f"resumed {node_id}", "node": node_id}
        if do == "transfer":
            if self.leader is None or self.leader == node_id:
                raise ActionError(f"cannot transfer to {node_id}: leader is {self.leader}")
            if node.paused:
                raise ActionError(f"cannot transfer to {node_id}: it is paused (SIGSTOP); resume it first")
            task = self._spawn(self._transfer(self.leader, node_id))
            return {"done": f"transferring leadership to {node_id}", "node": node_id, "_task": task}
        if do == "leave":
            self._record("leave", node_id, "leaving the formation and the cluster")
            return {"done": f"node {node_id} leaving", "node": node_id, "_task": self._spawn(self._leave(node_id))}
        raise ActionError(f"cannot {do}")

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _transfer(self, leader: int, target: int) -> dict:
        """Ask the leader to hand over; the `transfer` row is written only when it agreed."""
        answer = await self._admin(leader, {"op": "transfer", "target": target})
        if "error" not in answer:
            self._record("transfer", target, f"leadership from {leader}")
        return answer

    async def _admin(self, node_id: int, request: dict) -> dict:
        client = AdminClient(self._addr(node_id), self.settings.cluster.cluster_id, self.token, timeout=2.0)
        try:
            return await client.request(request)
        except Exception as exc:
            log.warning("node %d: %s failed: %s", node_id, request.get("op"), exc)
            return {"error": str(exc)}
        finally:
            await client.close()

    async def _admin_all(self, request: dict) -> None:
        await asyncio.gather(*(self._admin(n.id, request) for n in self.nodes.values() if n.running))

    async def _on_leader(self, request: dict, timeout: float = 10.0) -> dict:
        """Send `request` to whoever leads, retrying through elections and
        refusals (e.g. a membership change still in flight)."""
        deadline = time.monotonic() + timeout
        answer: dict = {"error": "no leader"}
        while time.monotonic() < deadline:
            if self.leader is not None:
                answer = await self._admin(self.leader, request)
                if "error" not in answer:
                    return answer
            await asyncio.sleep(0.05)
        raise ActionError(f"{request['op']} failed: {answer.get('error')}")

    async def _join(self, node_id: int) -> str | None:
        """Returns None once node_id is in the formation and the configuration
        (a voter, or a learner while the voting set is full), else why not."""
        self.keeper.joining.add(node_id)
        try:
            # The formation grows at once (the leader moves the new agent from
            # this frame on); the Raft membership follows as it catches up.
            await self._on_leader({"op": "join_formation", "id": node_id})
            request = {"op": "add_learner", "id": node_id}
            if self.network is not None:  # a new host: its address travels in the configuration entry
                request["address"] = "%s:%d" % self.network.address(node_id)
            await self._on_leader(request)
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:  # promote once it has caught up
                leader = self.nodes.get(self.leader) if self.leader is not None else None
                st = leader.status if leader else {}
                if st.get("progress", {}).get(str(node_id), -1) >= st.get("commit", 1 << 62):
                    break
                await asyncio.sleep(0.02)
            if self.keeper.wants_voter(self):  # else it stays a learner: the voting set is full
                await self._on_leader({"op": "promote", "id": node_id})
                self._record("config", node_id, "promoted from learner to voter")
        except ActionError as exc:
            self.errors.append(f"join {node_id}: {exc}")
            log.error("join %d: %s", node_id, exc)
            return str(exc)
        finally:
            self.keeper.joining.discard(node_id)
        return None

    async def _leave(self, node_id: int) -> str | None:
        """Returns None once node_id is out of the configuration and stopped, else why not."""
        error = None
        node = self.nodes[node_id]
        try:
            await self._on_leader({"op": "leave_formation", "id": node_id})
            await self._on_leader({"op": "remove", "id": node_id})
            node.left = True  # out of the configuration: gone for good
            (self.run_dir.node_dir(node_id) / "left").write_text(f"frame {self.frame}\n")
        except ActionError as exc:
            self.errors.append(f"leave {node_id}: {exc}")
            error = str(exc)
        await asyncio.sleep(0.5)  # let it learn that its removal is committed
        if node.running:
            node.stopped = True
            _signal(node.proc, signal.SIGCONT)
            _signal(node.proc, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        while node.running and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return error or (f"node {node_id} did not stop on SIGTERM" if node.running else None)

    # --- the control socket ------------------------------------------------------------------

    async def _serve_control(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    request = json.loads(line)
                    answer = self._control(request)
                    if asyncio.iscoroutine(answer):
                        answer = await answer
                except (ValueError, ActionError, LaunchError) as exc:
                    answer = {"error": str(exc)}
                writer.write(json.dumps(answer).encode() + b"\n")
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    def _control(self, request: dict) -> dict:
        verb = request.get("verb")
        if verb == "down":
            self.stop_requested.set()
            return {"ok": True, "done": "stopping"}
        if verb == "info":
            return {"ok": True, "pid": os.getpid(), "leader": self.leader, "term": self.term, "frame": self.frame,
                    "network": "netns " + self.network.prefix if self.network is not None else "loopback",
                    "nodes": {str(n.id): {"pid": n.proc.pid if n.proc else None, "running": n.running,
                                          "paused": n.paused, "left": n.left}
                              for n in self.nodes.values()}}
        action = Action.from_dict({k: v for k, v in request.items() if k not in ("verb", "wait")} | {"do": verb},
                                  "request")
        reply = {"ok": True} | self.perform(action)
        if not request.get("wait", True):
            reply.pop("_task", None)
            return reply
        return outcome.outcome(self, action, reply)  # answered once it happened (or not)


async def _first_error(tasks: list) -> str | None:
    errors = [e for e in await asyncio.gather(*tasks) if e]
    return "; ".join(errors) or None


def _signal(proc, sig: int) -> None:
    """Signal a node this supervisor started.  Through its Popen, never a
    bare pid: Popen signals only a child not yet reaped, and only a reaped
    child's pid can be reused by another process (cluster/pids.py)."""
    try:
        proc.send_signal(sig)
    except ProcessLookupError:
        pass
