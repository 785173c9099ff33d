"""Joins and leaves: real Raft membership changes, driven through the leader.

A new process starts outside the cluster; the leader puts it into the
formation at once (the leader moves the new agent from that frame on), adds
it as a learner, and promotes it once it has caught up -- unless the voting
set is full (cluster/supervisor/voters.py, the VoterKeeper, decides), when it stays a
learner; one that does not catch up is not promoted, and the join fails.
A node that leaves is taken out of the formation, then out of the
configuration, and stopped only once a configuration without it is
committed (else it keeps running, and the leave fails).  Every request goes
to whoever leads, retried through elections and refusals.  `Membership` is the part of
cluster/supervisor/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from typing import TYPE_CHECKING, Callable

from cluster.actions import ActionError
from cluster.process import send_signal
from cluster.supervisor.voters import FULL, VoterKeeper, promotion_blocked
from rafting.net import AdminClient

if TYPE_CHECKING:
    from cluster.supervisor.netns import Network
    from cluster.rundir import RunDir
    from cluster.supervisor.watch import NodeProc
    from rafting.settings import Settings

log = logging.getLogger(__name__)

LEAVE_COMMIT_S = 8.0
"""How long a leave waits for a configuration without the node to be
committed: the leader may change on the way (an election, its no-op
committed), and a removal appended by a leader cut off from the majority of
the voters never commits."""
STOP_S = 5.0
"""... and then for the node to stop on SIGTERM."""
JOIN_CATCH_UP_S = 20.0
"""How long a joined node may take to catch up before it would be promoted."""


class Membership:
    """Admin requests, joins and leaves (mixed into Supervisor)."""

    run_dir: RunDir
    settings: Settings
    token: str
    network: Network | None
    nodes: dict[int, NodeProc]
    leader: int | None
    frame: int
    keeper: VoterKeeper
    errors: list[str]
    term: int
    leave_commit_s: float = LEAVE_COMMIT_S
    # from the other rooms
    _addr: Callable[[int], tuple[str, int]]
    _record: Callable[..., None]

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
            node = self.nodes[node_id]
            node.member_since = node.join_config = (await self._on_leader(request))["index"]
            why = await self._until_promotable(node_id, time.monotonic() + JOIN_CATCH_UP_S)
            if why is None:
                node.join_config = (await self._on_leader({"op": "promote", "id": node_id}))["index"]
                self._record("config", node_id, "promoted from learner to voter")
            elif not why.startswith(FULL):  # else it stays a learner: the voting set is full
                raise ActionError(f"it joined as a learner but was not promoted within {JOIN_CATCH_UP_S:g} s: {why}")
        except ActionError as exc:
            self.errors.append(f"join {node_id}: {exc}")
            log.error("join %d: %s", node_id, exc)
            return str(exc)
        finally:
            self.keeper.joining.discard(node_id)
        return None

    async def _until_promotable(self, node_id: int, deadline: float) -> str | None:
        """None once node_id may be promoted (cluster/supervisor/voters.py: caught up, and
        not needed for a quorum); else, by `deadline` -- or once it has caught
        up, if the voting set is full -- why not."""
        why = "no leader"
        while time.monotonic() < deadline:
            view = self.keeper.view(self)
            if view is not None:
                why = promotion_blocked(view, self.keeper.size(view), node_id)
                if why is None or why.startswith(FULL) and view.match.get(node_id, -1) >= view.caught_up:
                    return why
            await asyncio.sleep(0.05)
        return why

    async def _leave(self, node_id: int) -> str | None:
        """Returns None once a configuration without node_id is committed and
        the node is stopped; else why not -- and then the node keeps running
        (a removal only appended may still be truncated by the next leader,
        and a stopped member would leave the survivors a voter short)."""
        node = self.nodes[node_id]
        deadline = time.monotonic() + self.leave_commit_s
        try:
            await self._on_leader({"op": "leave_formation", "id": node_id},
                                  timeout=max(0.0, deadline - time.monotonic()))
        except ActionError as exc:
            return self._leave_failed(node_id, str(exc))
        why = await self._remove(node_id, deadline)
        if why is not None:
            return self._leave_failed(node_id, why)
        node.left = True  # out of a committed configuration: gone for good
        (self.run_dir.node_dir(node_id) / "left").write_text(f"frame {self.frame}\n")
        if node.running:
            node.stopped = True
            send_signal(node.proc, signal.SIGCONT)
            send_signal(node.proc, signal.SIGTERM)
        stop_by = time.monotonic() + STOP_S
        while node.running and time.monotonic() < stop_by:
            await asyncio.sleep(0.05)
        return f"node {node_id} did not stop on SIGTERM" if node.running else None

    async def _remove(self, node_id: int, deadline: float) -> str | None:
        """Ask whoever leads to remove node_id -- again whenever the leader
        or its term changes, since a new leader may have truncated the entry
        -- until a configuration without it is committed; None then, else
        why not by `deadline`."""
        asked: tuple[int, int, int] | None = None  # (leader, term, index) of the removal appended
        refused = "no leader"
        member_at = self.nodes[node_id].member_since  # the latest configuration known with it
        while True:
            with_it, without_it = self._committed_configurations(node_id)
            member_at = max(member_at, with_it)
            if without_it > member_at > 0:
                return None
            if time.monotonic() >= deadline:
                if not member_at:
                    return f"no configuration with it was seen committed within {self.leave_commit_s:g} s"
                if asked is None:
                    return f"no leader appended its removal within {self.leave_commit_s:g} s ({refused})"
                leader, term, index = asked
                commit = (self.nodes[leader].status if leader in self.nodes else {}).get("commit", "unknown")
                return (f"its removal, appended by leader {leader} in term {term} at index {index}, was not "
                        f"committed within {self.leave_commit_s:g} s (that leader's commit index: {commit}); "
                        f"it is committed later if a majority of the voters comes to hold it")
            leader = self.leader
            if leader is not None and (asked is None or asked[:2] != (leader, self.term)):
                answer = await self._admin(leader, {"op": "remove", "id": node_id})
                if "index" in answer:
                    asked = (leader, self.term, answer["index"])
                else:
                    refused = answer.get("error", refused)
            await asyncio.sleep(0.05)

    def _committed_configurations(self, node_id: int) -> tuple[int, int]:
        """The latest configuration index that the nodes' statuses show
        committed with node_id a member, and without it.  A node's own commit
        index says so, whoever it is: a committed entry is never lost, so a
        stale status is no lie about that.  Committed configurations are one
        history in index order, so a removal is committed when one without
        the node comes later than one with it (a status from before it
        joined lacks it too)."""
        member_at = removed_at = 0
        for other in self.nodes.values():
            st = other.status
            if "voters" not in st or st.get("config_index", 1 << 62) > st.get("commit", -1):
                continue
            if node_id in st["voters"] or node_id in st.get("learners", ()):
                member_at = max(member_at, st["config_index"])
            else:
                removed_at = max(removed_at, st["config_index"])
        return member_at, removed_at

    def _leave_failed(self, node_id: int, why: str) -> str:
        error = f"node {node_id} was not removed: {why}; it keeps running (`leave` may be asked again)"
        self.errors.append(f"leave {node_id}: {error}")
        log.error("leave %d: %s", node_id, error)
        return error
