"""The links in force: the supervisor's side of the `links` action and verb
(rafting/net/link_model.py is the nodes' side).

The supervisor keeps one [links] table, the run's to begin with, and every
`links` action changes it -- for every link, or for one pair's -- and is
recorded as one `links` row in events.csv (node empty), which the figures
draw.  Being the network's and not the swarm's, it is replicated nowhere:
each running node is sent the whole table, numbered, over its admin port
(`{"op": "links"}`), and holds it once it has answered (`NodeProc.links`);
`_keep_links` sends it again to any node that does not hold it -- one that
did not answer, one resumed after a pause, one restarted since (a process
starts with the run's cluster.toml, so until it is told it shapes its links
by the run's first table, for about one poll round).  `Links` is the part
of cluster/supervisor/supervisor.py's Supervisor that does this.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import TYPE_CHECKING, Any, Callable, Coroutine

from cluster.actions import Action, ActionError
from rafting.net.link_model import LinkSettings, describe_links
from rafting.settings import SettingsError, build

if TYPE_CHECKING:
    from cluster.supervisor.watch import NodeProc
    from rafting.settings import Settings

log = logging.getLogger(__name__)

LINKS_RETRY_S = 0.5
"""How soon a node that did not take the links in force is asked again."""


class Links:
    """The [links] table in force and the nodes that hold it (mixed into Supervisor)."""

    settings: Settings
    nodes: dict[int, NodeProc]
    links: LinkSettings  # in force: the run's, then as each `links` action left it
    _links_epoch: int
    _record: Callable[..., None]
    _spawn: Callable[[Coroutine], asyncio.Task]
    _admin: Callable[[int, dict], Coroutine[Any, Any, dict]]

    def _links_action(self, action: Action) -> dict:
        pair = (action.group[0], action.group[1]) if action.group else None
        try:
            new = self.links.changed(dict(action.links), pair)
        except ValueError as exc:
            raise ActionError(str(exc)) from None
        self.links = new
        changed = ", ".join(f"{key} {value:g}" for key, value in action.links)
        whom = f"pair {pair[0]},{pair[1]}" if pair else "every link"
        self._record("links", None, f"{changed} for {whom}; now {describe_links(new)}")
        self._keep_links()
        return {"done": f"links: {changed} for {whom} (now {describe_links(new)})"}

    def _keep_links(self) -> None:
        """Send the links in force to every running, unpaused node that does
        not hold them (one request in flight per node)."""
        now = time.monotonic()
        for node in self.nodes.values():
            if not node.running or node.paused or node.left or node.links == self.links:
                continue
            if node.linking is not None and not node.linking.done() or now < node.links_retry_at:
                continue
            node.linking = self._spawn(self._tell_links(node))

    async def _tell_links(self, node: NodeProc) -> None:
        proc, want = node.proc, self.links
        self._links_epoch += 1  # numbered: a node applies none older than one it applied
        answer = await self._admin(node.id, {"op": "links", "links": want.to_table(), "epoch": self._links_epoch})
        if node.proc is not proc:
            return  # restarted meanwhile: _keep_links tells the new process
        try:
            node.links = build(LinkSettings, answer["links"], f"node {node.id}'s links") if "links" in answer else None
        except SettingsError as exc:
            log.warning("node %d answered links with a table that does not read: %s", node.id, exc)
            node.links = None
        if node.links is None:
            log.info("node %d did not take the links (%s); asking again", node.id, answer.get("error"))
            node.links_retry_at = time.monotonic() + LINKS_RETRY_S
        self._keep_links()  # the table may have changed while it was asked

    def links_owed(self) -> list[int]:
        """The running nodes that do not hold the links in force."""
        return [n.id for n in self.nodes.values() if n.running and not n.left and n.links != self.links]
