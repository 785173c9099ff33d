"""Leadership transfer (thesis §3.10).

The leader picks a target (or is given one), stops taking proposals, brings
the target's log up to date through ordinary replication, then sends it
TimeoutNow; the target campaigns at once, without a Pre-Vote round, and its
RequestVote carries `transfer` so that followers within a live leader's
lease still answer it (elections.py).  A transfer that has not finished
within an election timeout is abandoned.
"""

from __future__ import annotations

from rafting.raft.errors import NotLeader
from rafting.raft.messages import TimeoutNow
from rafting.raft.state import NodeState, Role


class Transfer(NodeState):
    def transfer_leadership(self, target: int | None = None) -> int:
        """Thesis §3.10: bring `target` up to date, then tell it to start an
        election at once.  Proposals are refused meanwhile; the transfer is
        abandoned after an election timeout.  With no target, the most
        caught-up other voter is chosen.  Returns the target."""
        if self.role is not Role.LEADER:
            raise NotLeader(self.leader_id)
        if target is None:
            others = sorted(p for p in self.config.voters if p != self.id)
            if not others:
                raise ValueError("no other voter to transfer to")
            target = max(others, key=lambda p: self.progress[p].match)
        if target == self.id:
            return target
        if target not in self.config.voters:
            raise ValueError(f"node {target} is not a voter")
        self.transfer_target = target
        self._transfer_elapsed = 0
        if self.progress[target].match == self.log.last_index:
            self._send(target, TimeoutNow(self.term, self.id))
        else:
            self._send_append(target)
        return target

    def _on_timeout_now(self, sender: int, msg: TimeoutNow) -> None:
        if self.role is Role.LEADER or not self._may_campaign():
            return
        self.leader_id = sender
        self._campaign(pre_vote=False, transfer=True)

    def _tick_transfer(self) -> None:
        """A transfer not done within an election timeout is abandoned, and
        proposals are taken again (thesis §3.10)."""
        if self.transfer_target is not None:
            self._transfer_elapsed += 1
            if self._transfer_elapsed >= self.settings.election_ticks_min:
                self.transfer_target = None

    def _transfer_if_caught_up(self, peer: int) -> None:
        """`peer` acknowledged entries: if it is the target and now holds
        the whole log, tell it to campaign."""
        if peer == self.transfer_target and self.progress[peer].match == self.log.last_index:
            self._send(peer, TimeoutNow(self.term, self.id))
