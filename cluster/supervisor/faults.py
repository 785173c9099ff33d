"""The faults the supervisor injects, as a user would: signals to processes,
and partitions through the nodes' admin port -- or, with `--netns`, through
the network itself: links taken down or moved (cluster/supervisor/netns.py).

Partitions.  `partition`, `isolate` and `heal` each replace the one fault
state the supervisor keeps, who hears whom (cluster/supervisor/reach.py), and each mode
carries it out by its own mechanism.  With `--netns` the links are put where
it says and read back from the kernel at once.  On loopback every node that
runs is sent the whole set of peers it must drop, and holds it once it has
answered (`NodeProc.blocked`); `_keep_reach` sends it again to any node that
does not hold it -- one that did not answer, one resumed after a pause, the
nodes that must drop one started since -- and a node restarted inside a
partition is handed its set on its command line, so it hears no one it
should not from its first message.

`perform(action)` carries out one action of a scenario's schedule or of
another shell's verb at once and says what it did, and to whom; joins and
leaves are handed to cluster/supervisor/membership.py, and cluster/supervisor/outcome.py waits for
what a verb asked for to be visible.  `Faults` is the part of
cluster/supervisor/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import time
from typing import TYPE_CHECKING, Any, Callable, Coroutine

from cluster.supervisor import netns, netns_reaper
from cluster.actions import Action, ActionError
from cluster.supervisor.launch import LaunchError
from cluster.process import send_signal
from cluster.supervisor.reach import Reach, not_applied

if TYPE_CHECKING:
    from cluster.rundir import RunDir
    from cluster.supervisor.watch import NodeProc
    from rafting.settings import Settings

log = logging.getLogger(__name__)

REACH_RETRY_S = 0.5
"""How soon a node that did not take the fault state is asked again."""


class Faults:
    """Resolving a target, injecting a fault, the --netns network (mixed into Supervisor)."""

    run_dir: RunDir
    settings: Settings
    nodes: dict[int, NodeProc]
    leader: int | None
    network: netns.Network | None
    reach: Reach  # who hears whom (cluster/supervisor/reach.py): what partition, isolate and heal last made it
    _reach_epoch: int  # the number of the last block set sent to a node
    last_killed: int | None
    errors: list[str]
    _reaper: Any
    # from the other rooms
    _start: Callable[..., NodeProc]
    _record: Callable[..., None]
    _spawn: Callable[[Coroutine], asyncio.Task]
    _admin: Callable[[int, dict], Coroutine[Any, Any, dict]]
    _join: Callable[[int], Coroutine[Any, Any, str | None]]
    _leave: Callable[[int], Coroutine[Any, Any, str | None]]
    _links_action: Callable[[Action], dict]

    # --- the network of a --netns run (cluster/supervisor/netns.py) ---------------------------------------

    def _make_network(self) -> None:
        network = netns.Network.load(self.run_dir.path)
        if network is None:
            raise LaunchError(f"--netns: no {netns.STATE_FILE} in {self.run_dir.path}; start with `up --netns`")
        self.network = network
        self._reaper = netns_reaper.start_reaper(self.run_dir.path, os.getpid())  # before anything exists to leak
        try:
            network.create([])
        finally:
            network.save(self.run_dir.path)

    def _unmake_network(self) -> None:
        if self.network is None:
            return
        for problem in netns_reaper.cleanup(self.run_dir.path):
            self.errors.append(f"netns: {problem}")
            log.error("netns: %s", problem)
        if self._reaper is not None and self._reaper.poll() is None:
            self._reaper.terminate()
            self._reaper.wait()
        (self.run_dir.path / netns.REAPER_PID_FILE).unlink(missing_ok=True)

    def _network_fault(self, action: Action) -> dict:
        """partition / isolate / heal: the fault state replaced whole, then
        carried out -- links moved or taken down (--netns), else every node
        told whose traffic to drop (cluster/supervisor/outcome.py waits for their answers)."""
        members = sorted(n for n, node in self.nodes.items() if not node.left)
        if action.do == "isolate":
            node_id = self.resolve(action.node)
            if node_id not in self.nodes:
                raise ActionError(f"no node {node_id} in this cluster")
            reach, node = Reach.cut({node_id}), node_id
        elif action.do == "heal":
            reach, node = Reach(), None
        else:
            group = set(action.group)
            if group - set(self.nodes):
                raise ActionError(f"no node {', '.join(map(str, sorted(group - set(self.nodes))))} in this cluster")
            if not set(members) - group:
                raise ActionError("a partition needs nodes on both sides")
            reach, node = Reach.cut(group), None
        self.reach = reach
        groups = reach.describe(members)
        problems: dict[int, str] = {}
        if self.network is not None:
            detail, problems = self.network.apply(reach.groups(self.network.nodes))
        else:
            self._keep_reach()
            detail = "in-process: each node drops the traffic of every node outside its group"
        if action.do == "isolate":
            self._record("partition", node, f"node {node} isolated: {groups}; {detail}")
            done = f"isolated {node}: {groups} ({detail})"
        elif action.do == "heal":
            self._record("heal", None, f"{groups}; {detail}")
            done = f"healed: {groups} ({detail})"
        else:
            cut, rest = reach.groups(members)
            self._record("partition", None, f"{cut} cut off from {rest}; {detail}")
            done = f"partitioned {groups} ({detail})"
        if problems:
            raise ActionError(f"{done}, but {not_applied(problems)}")
        return {"done": done, "node": node}

    def _place_in_network(self, node_id: int) -> None:
        """--netns: a node's new "host" joins the group the fault state puts it in."""
        network = self.network
        assert network is not None
        network.add_node(node_id)
        if not self.reach.healed:
            detail, problems = network.apply(self.reach.groups(network.nodes))
            if problems:
                raise ActionError(f"node {node_id}'s link cannot be placed ({detail}): {not_applied(problems)}")

    # --- the fault state on loopback: every node holds its block set ---------------------

    def _keep_reach(self) -> None:
        """Send the peers it must drop to every running, unpaused node that
        does not hold them (one request in flight per node: its answer is
        what it holds)."""
        if self.network is not None:
            return
        ids, now = set(self.nodes), time.monotonic()
        for node in self.nodes.values():
            if not node.running or node.paused or node.left or (self.reach.healed and node.blocked == frozenset()):
                continue
            if node.reaching is not None and not node.reaching.done() or now < node.reach_retry_at:
                continue
            want = self.reach.blocked(node.id, ids)
            if node.blocked != want:
                node.reaching = self._spawn(self._tell_reach(node, want))

    async def _tell_reach(self, node: NodeProc, want: frozenset[int]) -> None:
        proc = node.proc
        self._reach_epoch += 1  # numbered: a node applies none older than one it applied
        request = {"op": "partition", "peers": sorted(want)} if want else {"op": "heal"}
        request["epoch"] = self._reach_epoch
        answer = await self._admin(node.id, request)
        if node.proc is not proc:
            return  # restarted meanwhile: it started with the state on its command line
        if "blocked" in answer:
            node.blocked, node.reach_error = frozenset(answer["blocked"]), ""
        else:
            node.blocked, node.reach_error = None, f"did not answer ({answer.get('error')})"
            node.reach_retry_at = time.monotonic() + REACH_RETRY_S
        self._keep_reach()  # the state may have changed while it was asked

    def reach_owed(self) -> dict[int, str]:
        """The running nodes that do not hold the fault state, and why
        (loopback; with --netns the network holds it for every node)."""
        if self.network is not None:
            return {}
        ids, owed = set(self.nodes), {}
        for node in self.nodes.values():
            if node.running and not node.left and node.blocked != self.reach.blocked(node.id, ids):
                owed[node.id] = ("paused (SIGSTOP): the supervisor gives it the state in force when it resumes"
                                 if node.paused else node.reach_error or "no answer yet")
        return owed

    def reach_held(self, node_id: int) -> str:
        """What a node holds of the fault state, in words."""
        if self.reach.healed:
            return "healed: it hears every node"
        members = [n for n, node in self.nodes.items() if not node.left]
        return f"in the partition in force, {self.reach.describe(members)}"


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
            # Each node's own outcome (cluster/supervisor/outcome.py says one line per node): its error or None, in order.
            return {"done": f"joining {action.count} node(s)", "node": new_id, "nodes": list(joins),
                    "_task": self._spawn(asyncio.gather(*joins.values()))}
        if do == "links":
            return self._links_action(action)
        if do in ("partition", "isolate", "heal"):
            try:
                return self._network_fault(action)
            except netns.NetnsError as exc:
                raise ActionError(str(exc)) from None
            finally:
                if self.network is not None:
                    self.network.save(self.run_dir.path)
        if do == "reshape":
            if self.leader is None:
                raise ActionError("cannot reshape: no leader")
            request = {"op": "reshape", **dict(action.shape), "timeout": 5.0}
            return {"done": f"reshaping to {dict(action.shape)['shape']}", "node": self.leader,
                    "_task": self._spawn(self._reshape(self.leader, request, action.describe()))}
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
            self._keep_reach()  # resumed: what changed while it was stopped
            return {"done": f"sent {signal.Signals(sig).name} to {node_id} (pid {node.proc.pid})", "node": node_id}
        if do == "resume":
            node.paused = False
            send_signal(node.proc, signal.SIGCONT)
            self._keep_reach()  # what changed while it was stopped
            self._record("simulate recovery", node_id, "SIGCONT")
            return {"done": f"resumed {node_id}", "node": node_id}
        if do == "transfer":
            # The target's own state first: a paused target is refused as such
            # even while pausing it (it led) has left no leader known yet.
            if node is not None and node.paused:
                raise ActionError(f"cannot transfer to {node_id}: it is paused (SIGSTOP); resume it first")
            if self.leader is None:
                raise ActionError(f"cannot transfer to {node_id}: no leader is known right now "
                                  f"(an election may be under way); try again")
            if self.leader == node_id:
                raise ActionError(f"cannot transfer to {node_id}: it leads already")
            task = self._spawn(self._transfer(self.leader, node_id))
            return {"done": f"transferring leadership to {node_id}", "node": node_id, "_task": task}
        if do == "leave":
            self._record("leave", node_id, "leaving the formation and the cluster")
            return {"done": f"node {node_id} leaving", "node": node_id, "_task": self._spawn(self._leave(node_id))}
        raise ActionError(f"cannot {do}")


    async def _reshape(self, leader: int, request: dict, what: str) -> dict:
        """Ask the leader to reshape the formation; the `reshape` row is written once it is applied."""
        answer = await self._admin(leader, request)
        if "error" not in answer:
            self._record("reshape", leader, f"{what}: {answer.get('done', '')}")
        return answer

    async def _transfer(self, leader: int, target: int) -> dict:
        """Ask the leader to hand over; the `transfer` row is written only when it agreed."""
        answer = await self._admin(leader, {"op": "transfer", "target": target})
        if "error" not in answer:
            self._record("transfer", target, f"leadership from {leader}")
        return answer
