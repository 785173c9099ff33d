"""Membership changes, one server at a time (thesis §4.1).

Add a learner (it receives the log and counts towards nothing), promote a
learner to voter, demote a voter, remove a member.  A configuration is a
CONFIG entry (its bytes: codec.py) and takes effect when it is appended --
on every node, leader or not (log.py keeps the configuration in force at
each index, and falls back when one is truncated).  One change may be
uncommitted at a time, and a new leader makes no change before its term's
first entry is committed (the fix Ongaro posted in 2015 for the
single-server bug).  Every change is a proposal, so only the leader makes
one, and never during a leadership transfer.  A removed leader steps down
once its removal is committed, handing over to the most caught-up voter.
"""

from __future__ import annotations

from rafting.raft import codec
from rafting.raft.errors import ConfigChangeRefused, NotLeader
from rafting.raft.messages import ClusterConfig, EntryKind, TimeoutNow
from rafting.raft.observations import SteppedDown
from rafting.raft.progress import Progress
from rafting.raft.state import NodeState, Role


class Membership(NodeState):
    def add_learner(self, node_id: int, address: str | None = None) -> int:
        """`address` (an opaque "host:port") travels in the configuration
        entry, so every member learns where the new node listens."""
        config = self.config
        if node_id in config.members:
            raise ConfigChangeRefused(f"node {node_id} is already a member")
        entry = (node_id, address) if address else None
        return self._change_config(config.changed(config.voters, config.learners | {node_id}, entry))

    def promote(self, node_id: int) -> int:
        config = self.config
        if node_id not in config.learners:
            raise ConfigChangeRefused(f"node {node_id} is not a learner")
        return self._change_config(config.changed(config.voters | {node_id}, config.learners - {node_id}))

    def demote(self, node_id: int) -> int:
        """A voter becomes a learner: it keeps receiving the log but no longer
        counts towards a quorum -- for quorum, a single-server removal (§4.1)."""
        config = self.config
        if node_id not in config.voters:
            raise ConfigChangeRefused(f"node {node_id} is not a voter")
        if config.voters == {node_id}:
            raise ConfigChangeRefused("cannot demote the last voter")
        return self._change_config(ClusterConfig(config.voters - {node_id}, config.learners | {node_id}))

    def remove(self, node_id: int) -> int:
        config = self.config
        if node_id not in config.members:
            raise ConfigChangeRefused(f"node {node_id} is not a member")
        if config.voters == {node_id}:
            raise ConfigChangeRefused("cannot remove the last voter")
        return self._change_config(config.changed(config.voters - {node_id}, config.learners - {node_id}))

    def _change_config(self, new: ClusterConfig) -> int:
        if self.role is not Role.LEADER:
            raise NotLeader(self.leader_id)
        if self.log.config_index > self.commit_index:
            raise ConfigChangeRefused("the previous membership change is not committed yet")
        if self.log.term_at(self.commit_index) != self.term:
            raise ConfigChangeRefused("this leader has not committed an entry of its term yet")
        return self._propose(EntryKind.CONFIG, codec.encode_config_bytes(new))

    def _reconcile_progress(self) -> None:
        members = self.config.members - {self.id}
        for peer in list(self.progress):
            if peer not in members:
                del self.progress[peer]
        for peer in members - self.progress.keys():
            self.progress[peer] = Progress(next=self.log.last_index + 1)

    def _hand_over_if_removed(self, voters: frozenset[int]) -> None:
        """Thesis §4.2.2: a leader removed from the configuration steps down
        once that configuration is committed -- here handing over to the
        most up-to-date of `voters` (those it just counted) first."""
        if self.id not in self.config.voters and self.log.config_index <= self.commit_index:
            # Our own removal is committed: hand over to the most up-to-date voter.
            target = max(self.progress, key=lambda p: self.progress[p].match if p in voters else -1, default=None)
            if target in voters:
                self._send(target, TimeoutNow(self.term, self.id))
            self._observe(SteppedDown(self.term, "its own removal is committed"
                                      + (f"; handing over to {target}" if target in voters else "")))
            self._become_follower(self.term, None)
