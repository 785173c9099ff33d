"""Input forwarding, under agent control: once a frame is applied, each
agent computes its own input for the next one and hands it to the leader.
A follower refuses proposals (rafting/raft/node.py, `NotLeader`), so the
input goes over the admin protocol; the leader proposes its own directly.
"""

from __future__ import annotations

import asyncio
import logging

from rafting.agent.machine import FormationMachine
from rafting.agent.peers import Peers
from rafting.formation import LawError
from rafting.net import AdminClient
from rafting.raft import RaftNode, Role
from rafting.settings import Settings

log = logging.getLogger(__name__)


class InputForwarder:
    def __init__(self, node_id: int, settings: Settings, token: str, raft: RaftNode,
                 machine: FormationMachine, peers: Peers) -> None:
        self.id = node_id
        self._settings = settings
        self._token = token
        self._raft = raft
        self._machine = machine
        self._peers = peers
        self._leader_client: AdminClient | None = None
        self._sent_frame = -1  # the frame our last input was for

    def send_own_input(self) -> None:
        """Our input for the next frame, once per frame."""
        swarm = self._machine.swarm
        if self._sent_frame == swarm.frame + 1:
            return
        self._sent_frame = swarm.frame + 1
        try:
            command = swarm.next_input_command(self.id)
        except LawError as exc:  # the same on every node: this agent sends nothing, and stays put
            log.error("%s (epoch %d): no input from agent %d", exc, swarm.epoch, self.id)
            return
        if self._raft.role is Role.LEADER:
            self._raft.propose(command)
        elif self._raft.leader_id is not None:
            asyncio.ensure_future(self._forward(command, self._raft.leader_id))

    async def _forward(self, data: bytes, leader: int) -> None:
        try:
            address = self._peers.address_of(leader)
            if self._leader_client is None or self._leader_client.addr != address:
                if self._leader_client is not None:
                    await self._leader_client.close()
                self._leader_client = AdminClient(address, self._settings.cluster.cluster_id, self._token,
                                                  config=self._settings.net)
            await self._leader_client.request({"op": "propose", "data": data})
        except Exception as exc:  # the leader may be gone; the next frame retries
            log.debug("forwarding input to %d failed: %s", leader, exc)
            self._sent_frame = -1

    async def close(self) -> None:
        if self._leader_client is not None:
            await self._leader_client.close()
