"""What the supervisor sees: every node's process and status, who leads, the
frame the swarm is at, and the live status line.

One round of the supervisor's loop polls the nodes' admin ports (the leader
every round, the others in turn) and notices every process exit -- its own
kills and anybody's `kill -9` -- and records it.  `Watch` is the part of
cluster/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from rafting.net import AdminClient

if TYPE_CHECKING:
    from cluster.netns import Network
    from rafting.settings import Settings

POLL_S = 0.02
POLL_OTHERS_S = 1.0


@dataclass
class NodeProc:
    id: int
    proc: Any = None  # subprocess.Popen, or the zygote's child (cluster/zygote.py)
    status: dict = field(default_factory=dict)
    client: AdminClient | None = None
    stopped: bool = False  # we stopped it on purpose (leave / down)
    paused: bool = False  # we sent it SIGSTOP (and no SIGCONT since)
    left: bool = False  # it left the cluster: gone for good (`join` brings a new node)

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Watch:
    """Polling, exits and the status line (mixed into Supervisor, whose
    __init__ sets the attributes named here)."""

    settings: Settings
    token: str
    network: Network | None
    nodes: dict[int, NodeProc]
    leader: int | None
    last_leader: int | None
    term: int
    frame: int
    max_error: float | None
    live: bool
    _round: int
    _last_line: float
    _voters: set[int]
    _record: Callable[..., Any]  # Supervisor's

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

    async def _status(self, node: NodeProc) -> None:
        try:
            if node.client is None:
                node.client = AdminClient(self._addr(node.id), self.settings.cluster.cluster_id, self.token, timeout=0.5)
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
