"""The agent's side of the link model (rafting/net/link_model.py): where
each agent is, by this node's own applied state, and what is said when a
peer leaves radio range or comes back into it.

Range is judged on the positions this node has applied -- every node holds
every agent's committed position (DESIGN.md) -- so connectivity changes as
the swarm moves, on each node as it sees the swarm.  Before the swarm's
first entry is applied, an agent is where the first leader will put it (its
draw from the formation's seed: rafting/formation/commands.py
`draw_position`), so range counts from the very first election.
"""

from __future__ import annotations

import logging

from rafting.agent.machine import FormationMachine
from rafting.agent.telemetry import Telemetry
from rafting.formation import draw_position
from rafting.net.link_model import LinkModel, LinkSettings, Position

log = logging.getLogger(__name__)


class Radio:
    """Positions for a node's LinkModel, read from its swarm once a frame."""

    def __init__(self, node_id: int, settings: LinkSettings, machine: FormationMachine,
                 telemetry: Telemetry) -> None:
        self.id = node_id
        self._machine = machine
        self._telemetry = telemetry
        self._seen: tuple[object, int, int] | None = None  # (swarm, frame, epoch) of `_where`
        self._where: dict[int, Position] = {}
        self.model = LinkModel(node_id, settings, self.position_of, self._range_changed)

    def position_of(self, agent: int) -> Position | None:
        swarm = self._machine.swarm
        if not swarm.initialized:
            return _start(swarm.settings, agent)
        key = (swarm, swarm.frame, swarm.epoch)
        if key != self._seen:
            self._seen = key
            self._where = {a: (float(x), float(y)) for a, (x, y) in zip(swarm.agents, swarm.positions)}
        return self._where.get(agent) or _start(swarm.settings, agent)

    def _range_changed(self, peer: int, in_range: bool, distance: float) -> None:
        link = self.model.link(peer)
        if in_range:
            at = f" at {distance:.3g} m" if distance == distance else ""
            detail = f"node {peer} is in range again{at} (range {link.range:g} m)" if link.range else \
                f"node {peer}: range unlimited again"
            log.info("%s", detail)
            self._telemetry.event("in range", detail)
        else:
            detail = f"node {peer} is out of range at {distance:.3g} m (range {link.range:g} m)"
            log.info("%s", detail)
            self._telemetry.event("out of range", detail)


def _start(settings, agent: int) -> Position:
    x, y = draw_position(settings, agent)
    return (float(x), float(y))
