"""The admin operations a node serves (rafting/net/admin.py carries them):
`{"op": NAME, ...}` is answered by `AdminHandlers.op_NAME`.

status (with `"followers": true`, a leader's nextIndex/matchIndex of each
follower), transfer, add_learner, promote, demote, remove (membership, thesis
§4.1), join_formation, leave_formation, formation (the swarm's), partition,
reshape (the formation's shape, answered once applied), heal (chaos), links (the
link model's delay, jitter, loss or range: rafting/net/link_model.py),
ending (the run ends: a peer that falls silent now was stopped, not
failed), shutdown, propose (with `wait`: answered once applied here), and
forget_lost_tail (the operator's way out of an abstention that blocks
elections, answered once it is durable).  A refusal is an answer
`{"error": ...}` -- with `leader` when this node is not the leader -- never
a broken connection.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable, Callable
from typing import Any

from rafting.agent.machine import FormationMachine
from rafting.agent.telemetry import Telemetry
from rafting.cluster_file import format_address, parse_address
from rafting.formation import (add_agent_command, draw_position, formation_command, remove_agent_command,
                               reshape_command)
from rafting.net import Transport as NetTransport
from rafting.net.link_model import LinkSettings, describe_links
from rafting.raft import ConfigChangeRefused, NotLeader, RaftNode
from rafting.settings import build
from rafting.waiters import ProposalLost, Waiters

Request = dict[str, Any]


class AdminHandlers:
    def __init__(self, raft: RaftNode, machine: FormationMachine, telemetry: Telemetry, net: NetTransport,
                 waiters: Waiters, schedule: Callable[[], None], stop: Callable[[], None],
                 flush: Callable[[], bool]) -> None:
        self._raft = raft
        self._machine = machine
        self._telemetry = telemetry
        self._net = net
        self._waiters = waiters  # proposals with `wait`, by (index, term)
        self._schedule = schedule  # process the core's Ready at the end of this turn of the loop
        self._stop = stop
        self._flush = flush  # process the core's Ready now; False if that failed (the node then stops)
        # The newest partition (or heal) and links table applied, as their sender numbered them.
        self._epochs = {"partition": 0, "links": 0}

    def handle(self, request: Request) -> Request | Awaitable[Request]:
        """The answer to `request`, or an awaitable of it for one that waits
        (a proposal with `wait`): the admin server answers the others at
        once, several in one write (rafting/net/admin.py)."""
        op = request.get("op")
        handler = getattr(self, f"op_{op}", None) if isinstance(op, str) else None
        if handler is None:
            return {"error": f"unknown op {op!r}"}
        try:
            result = handler(request)
        except NotLeader as exc:
            return {"error": str(exc), "leader": exc.leader_hint}
        except (ConfigChangeRefused, ValueError, KeyError, TypeError) as exc:  # a SettingsError is a ValueError
            return {"error": f"{type(exc).__name__}: {exc}"}
        self._schedule()  # one Ready, at the end of this turn, for what the op changed
        return result

    def op_status(self, request: Request) -> Request:
        status = self._telemetry.status(followers=bool(request.get("followers"))) | {
            "blocked": sorted(self._net.blocked), "connections": self._net.connection_counts()}
        model = self._net.link_model
        if model is not None:
            status["links"] = model.status()
        return status

    def op_links(self, request: Request) -> Request:
        """Make the links exactly `links` (a whole [links] table) from now
        on.  The network's, not the swarm's: replicated nowhere.  The
        supervisor keeps the table in force and sends it whole (numbered,
        like a partition: an older one is not applied over a newer)."""
        model = self._net.link_model
        if model is None:
            return {"error": "this node has no link model"}
        table = request.get("links")
        if not isinstance(table, dict):
            raise ValueError("links needs the whole [links] table")
        settings = build(LinkSettings, table, "links")
        if self._newest(request, "links") and settings != model.settings:
            model.set(settings)
            self._telemetry.event("links", describe_links(settings))
        return {"ok": True, "links": model.settings.to_table()}

    def op_transfer(self, request: Request) -> Request:
        target = request.get("target")
        # With no target the core picks the most caught-up voter (thesis §3.10).
        target = self._raft.transfer_leadership(None if target is None else int(target))
        self._telemetry.event("transfer", f"leadership to {target}")
        return {"ok": True, "target": target}

    def op_add_learner(self, request: Request) -> Request:
        address = request.get("address")
        if address is not None:
            address = format_address(parse_address(address, "address"))  # refused here, not in the log
        return {"index": self._raft.add_learner(int(request["id"]), address)}

    def op_promote(self, request: Request) -> Request:
        return {"index": self._raft.promote(int(request["id"]))}

    def op_demote(self, request: Request) -> Request:
        return {"index": self._raft.demote(int(request["id"]))}

    def op_remove(self, request: Request) -> Request:
        return {"index": self._raft.remove(int(request["id"]))}

    def op_join_formation(self, request: Request) -> Request:
        """Put an agent into the formation: a known one back in, a new one
        added at a position drawn from the run's seed."""
        agent, swarm = int(request["id"]), self._machine.swarm
        if agent in swarm.agents:
            formation = sorted(set(swarm.formation) | {agent})
            return {"index": self._raft.propose(formation_command(formation))}
        position = draw_position(swarm.settings, agent)
        return {"index": self._raft.propose(add_agent_command(agent, position))}

    def op_leave_formation(self, request: Request) -> Request:
        return {"index": self._raft.propose(remove_agent_command(int(request["id"])))}

    def op_formation(self, request: Request) -> Request:
        return {"index": self._raft.propose(formation_command([int(a) for a in request["agents"]]))}

    def op_reshape(self, request: Request) -> Request | Awaitable[Request]:
        """The formation takes `shape` (with `spacing`, `heading`, `points`;
        each left out stays as it is): refused here when the swarm could not
        take it, else proposed and answered once applied -- a success only if
        the swarm then holds that shape (rafting/formation/changes.py)."""
        swarm = self._machine.swarm
        current = swarm.settings
        wanted = dataclasses.replace(
            current, shape=str(request.get("shape", current.shape)),
            spacing=float(request.get("spacing", current.spacing)),
            heading=float(request.get("heading", current.heading)),
            points=tuple((float(x), float(y)) for x, y in request.get("points", current.points)))
        wanted.validate(len(swarm.formation))  # a ValueError is the answer
        if not swarm.initialized:
            raise ValueError("the swarm is not set up yet")
        if wanted == current:
            return {"ok": True, "done": f"the formation is a {wanted.shape} already", "unchanged": True}
        data = reshape_command(wanted.shape, wanted.spacing, wanted.heading, wanted.points)
        index = self._raft.propose(data)
        term = self._raft.term
        waiter = self._waiters.expect(index, term)
        return self._reshaped(index, term, waiter, wanted, float(request.get("timeout", 5.0)))

    async def _reshaped(self, index: int, term: int, waiter: asyncio.Future, wanted: Any,
                        timeout: float) -> Request:
        answer = await self._applied(index, term, waiter, timeout, time.perf_counter())
        if "error" in answer:
            return answer
        now = self._machine.swarm.settings
        got = (now.shape, now.spacing, now.heading, now.points)
        if got != (wanted.shape, wanted.spacing, wanted.heading, wanted.points):
            return {"error": f"reshape at index {index} was refused when applied (the formation changed "
                             f"meanwhile?); the shape is {now.shape}", "index": index}
        return answer | {"ok": True, "done": f"the formation is now a {wanted.shape}"}

    def op_partition(self, request: Request) -> Request:
        """Drop the traffic of exactly `peers`: a partition replaces the one
        before it (the supervisor sends each node its whole set, cluster/supervisor/reach.py)."""
        peers = sorted({int(p) for p in request.get("peers", [])})
        if self._newest(request, "partition"):
            self._net.set_blocked(peers)
            self._telemetry.event("partition", f"dropping traffic with {peers}")
        return self._blocked()

    def op_heal(self, request: Request) -> Request:
        if self._newest(request, "partition"):
            self._net.heal()
            self._telemetry.event("heal")
        return self._blocked()

    def _newest(self, request: Request, kind: str) -> bool:
        """A numbered partition (or heal) or links table older than one of its
        kind applied is not applied: a request that waited out a pause
        (SIGSTOP) in the socket must not undo the one sent after it on
        another connection."""
        epoch = request.get("epoch")
        if epoch is None:
            return True
        if int(epoch) < self._epochs[kind]:
            return False
        self._epochs[kind] = int(epoch)
        return True

    def _blocked(self) -> Request:
        return {"ok": True, "blocked": sorted(self._net.blocked), "epoch": self._epochs["partition"]}

    def op_forget_lost_tail(self, request: Request) -> Request:
        return self.forget_lost_tail("an admin request: rafting-cluster forget-lost-tail")

    def forget_lost_tail(self, by: str) -> Request:
        """End this node's abstention by hand (RaftNode.forget_lost_tail: the
        way out when a majority truly lost synced records and no election
        can succeed), with a warning and an `abstain` row that name the risk.
        Answered once the hard state that ends it is durable, so that a
        success means it stays ended across a crash.  `by` says who asked
        (the admin request, or the node option at start)."""
        raft = self._raft
        if not raft.lost_tail_term:
            return {"error": "not abstaining: this node lost no synced entries, there is nothing to forget"}
        raft.forget_lost_tail()
        detail = self._telemetry.forgot_lost_tail(by)
        if not self._flush():
            return {"error": "the hard state that ends the abstention could not be saved; the node stops "
                             "(see its log)"}
        return {"ok": True, "done": f"node {raft.id} no longer abstains: it votes and campaigns again",
                "detail": detail}

    def op_ending(self, request: Request) -> Request:
        self._telemetry.run_ending()
        return {"ok": True}

    def op_shutdown(self, request: Request) -> Request:
        asyncio.get_running_loop().call_later(0.05, self._stop)
        return {"ok": True}

    def op_propose(self, request: Request) -> Request | Awaitable[Request]:
        """Propose `data`; with `wait`, answer once it is applied here, with
        the commit latency seen by this (leading) node.  The answer names
        the (index, term) the proposal got, and is a success only if the
        entry applied at that index has that term (rafting/waiters.py);
        otherwise it is an error saying "superseded, retry"."""
        data = request["data"]
        if not isinstance(data, bytes):
            raise TypeError("data must be bytes")
        began = time.perf_counter()
        index = self._raft.propose(data)  # EntryTooLarge (a ValueError) past max_entry_bytes
        term = self._raft.term
        if not request.get("wait"):
            return {"index": index, "term": term}
        # The waiter exists before the entry can be applied: a lone node
        # commits it in the very next process(), which handle() schedules
        # (not runs: proposals that arrive in one turn share one fsync).
        timeout = float(request.get("timeout", 5.0))
        return self._applied(index, term, self._waiters.expect(index, term), timeout, began)

    async def _applied(self, index: int, term: int, waiter: asyncio.Future, timeout: float,
                       began: float) -> Request:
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
