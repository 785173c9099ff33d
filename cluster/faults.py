"""The faults the supervisor injects, as a user would: signals to processes,
and partitions through the nodes' admin port -- or, with `--netns`, through
the network itself: links taken down or moved (cluster/netns.py).

`perform(action)` carries out one action of a scenario's schedule or of
another shell's verb at once and says what it did, and to whom; joins and
leaves are handed to cluster/membership.py, and cluster/outcome.py waits for
what a verb asked for to be visible.  `Faults` is the part of
cluster/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
from typing import TYPE_CHECKING, Any, Callable, Coroutine

from cluster import netns
from cluster.actions import Action, ActionError
from cluster.launch import LaunchError
from cluster.membership import first_error
from cluster.process import send_signal

if TYPE_CHECKING:
    from cluster.rundir import RunDir
    from cluster.watch import NodeProc
    from rafting.settings import Settings

log = logging.getLogger(__name__)


class Faults:
    """Resolving a target, injecting a fault, the --netns network (mixed into Supervisor)."""

    run_dir: RunDir
    settings: Settings
    nodes: dict[int, NodeProc]
    leader: int | None
    network: netns.Network | None
    last_killed: int | None
    errors: list[str]
    _reaper: Any
    # from the other rooms
    _start: Callable[..., NodeProc]
    _record: Callable[..., None]
    _spawn: Callable[[Coroutine], asyncio.Task]
    _admin: Callable[[int, dict], Coroutine[Any, Any, dict]]
    _admin_all: Callable[[dict], Coroutine[Any, Any, None]]
    _join: Callable[[int], Coroutine[Any, Any, str | None]]
    _leave: Callable[[int], Coroutine[Any, Any, str | None]]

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


    # --- actions ---------------------------------------------------------------------------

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
            joins = {}
            for _ in range(action.count):
                new_id = max(self.nodes) + 1
                self._start(new_id, join=True)
                self._record("join", new_id, "process started outside the cluster")
                joins[new_id] = self._spawn(self._join(new_id))
            # Each node's own outcome (cluster/outcome.py says one line per node): its error or None, in order.
            return {"done": f"joining {action.count} node(s)", "node": new_id, "nodes": list(joins),
                    "_task": self._spawn(asyncio.gather(*joins.values()))}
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
                node.signalled = True
            node.paused = sig == signal.SIGSTOP or (node.paused and sig != signal.SIGCONT)
            send_signal(node.proc, sig)
            return {"done": f"sent {signal.Signals(sig).name} to {node_id} (pid {node.proc.pid})", "node": node_id}
        if do == "resume":
            node.paused = False
            send_signal(node.proc, signal.SIGCONT)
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


    async def _transfer(self, leader: int, target: int) -> dict:
        """Ask the leader to hand over; the `transfer` row is written only when it agreed."""
        answer = await self._admin(leader, {"op": "transfer", "target": target})
        if "error" not in answer:
            self._record("transfer", target, f"leadership from {leader}")
        return answer
