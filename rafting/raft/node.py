"""One Raft server as a pure state machine (sans-I/O, after etcd-io/raft).

The caller feeds it `tick()`, `step(sender, message)`, `propose(data)` and
the membership and snapshot calls, then takes a `Ready` and, in this order:
  0. may send `early_messages` at once: a leader's AppendEntries promise
     nothing about its own disk, so it replicates while it writes (thesis
     §10.2.1) -- it counts itself towards a commit only once durable;
  1. persists `hard_state`, the `snapshot`, `truncate_from` and `entries`
     (one fsync covers them all -- and everything written before it -- unless
     `sync` is False: a learner's log need not survive a power cut, since it
     neither votes nor counts towards commit; see `Progress.counts_from` for
     what the leader does when a learner becomes a voter);
  2. sends `messages` -- only now, since they promise what was persisted
     (a granted vote, an acknowledged entry, a candidate's own vote);
  3. restores its state machine from `snapshot` if `restore` is set, and
     applies `committed`.  Committed entries are always already durable
     here (index <= the stable index), so step 3 may run before or during
     step 1;
  4. calls `advance(ready)`.
Nothing in the core reads a clock, a socket, a file or the global random:
time is ticks, randomness an injected `random.Random`.

A proposal made on a follower is refused with `NotLeader`, which carries the
leader the follower knows of (if any); the caller retries there.

`RaftNode` is the one public class.  Its parts live in rooms named for
what they hold, each a mixin over the shared state of `state.NodeState`:

  elections.py    terms, votes, Pre-Vote, Check-Quorum (§5.2, §5.4.1, §9.6)
  replication.py  AppendEntries both ways, flow control, commit (§5.3, §5.4.2)
  snapshots.py    compaction and InstallSnapshot (§7)
  membership.py   single-server membership changes (thesis §4.1)
  transfer.py     leadership transfer (thesis §3.10)
  lost_tail.py    a log that lost acknowledged entries, and abstention
  ready.py        the Ready handed to the caller; state.py what all share

Why mixins rather than helper objects: Raft's rules are not separable
state machines -- a vote resets the election timer, an acknowledgement
commits, a commit can end a transfer or a leader's term -- and they all
read and write the same few fields (term, role, log, progress, outbox).
Helper objects would either copy that state or reach back into the node
(`self.node.term` everywhere), which hides the rules behind indirection;
as mixins every rule still reads `self.term` as the paper writes it, and
each room is a page about one part of the paper.  The calls one room makes
into another are declared in `NodeState` for mypy --strict, so a room
cannot quietly depend on another's private details.  This module holds the
driving contract: tick, step, propose, ready, advance.
"""

from __future__ import annotations

from typing import Any, Callable

from rafting.raft.elections import Elections
from rafting.raft.errors import ConfigChangeRefused, EntryTooLarge, NotLeader
from rafting.raft.lost_tail import LostTail
from rafting.raft.membership import Membership
from rafting.raft.messages import (
    AppendEntries,
    AppendEntriesResponse,
    EntryKind,
    HardState,
    InstallSnapshot,
    InstallSnapshotResponse,
    Message,
    RequestVote,
    RequestVoteResponse,
    Snapshot,
    TimeoutNow,
)
from rafting.raft.ready import Ready, check_consistent
from rafting.raft.replication import Replication
from rafting.raft.snapshots import Snapshots
from rafting.raft.state import Role
from rafting.raft.transfer import Transfer

__all__ = ["ConfigChangeRefused", "EntryTooLarge", "NotLeader", "RaftNode", "Ready", "Role"]


class RaftNode(Elections, Replication, Snapshots, Membership, Transfer, LostTail):
    """One Raft server.  Construct it from what storage recovered:
    `RaftNode(node_id, settings, rng, initial_config=..., hard_state=...,
    snapshot=..., entries=...)` (see `NodeState.__init__`)."""

    # --- what others read (and `config`, `is_voter` from NodeState) ---------

    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def status(self) -> dict[str, object]:
        return {
            "id": self.id,
            "role": self.role.value,
            "term": self.term,
            "leader": self.leader_id,
            "commit": self.commit_index,
            "applied": self.applied_index,
            "last_index": self.log.last_index,
            "lost_tail_term": self.lost_tail_term,
            "lost_tail_index": self.lost_tail_index,
            "voters": sorted(self.config.voters),
            "learners": sorted(self.config.learners),
        }

    @property
    def term_started(self) -> bool:
        """A leader whose term has begun: an entry of its own term (the
        no-op it appends on election) is committed, so its commit index is
        final and proposals made now follow everything committed before."""
        return self.role is Role.LEADER and self.log.term_at(self.commit_index) == self.term

    # --- driving ------------------------------------------------------------

    def tick(self) -> None:
        self.now += 1
        if self.role is Role.LEADER:
            self._tick_leader()
            return
        self.election_elapsed += 1
        if self.election_elapsed >= self._timeout and self._may_campaign():
            self._campaign(pre_vote=self.settings.pre_vote)

    def step(self, sender: int, message: Message) -> None:
        if sender == self.id:
            return
        if message.term > self.term:
            if not self._accept_higher_term(sender, message):
                return
        elif message.term < self.term:
            self._answer_stale(sender, message)
            return
        handler = self._HANDLERS[type(message)]
        handler(self, sender, message)

    def propose(self, data: bytes) -> int:
        """Append a command to the log; returns its index.  It is committed
        when it shows up in a Ready's `committed`.  Raises EntryTooLarge past
        `max_entry_bytes`, so that every AppendEntries fits a frame."""
        if len(data) > self.settings.max_entry_bytes:
            raise EntryTooLarge(f"a proposal of {len(data)} bytes exceeds the limit of "
                                f"{self.settings.max_entry_bytes} bytes (max_entry_bytes)")
        return self._propose(EntryKind.NORMAL, data)

    def has_ready(self) -> bool:
        return bool(
            self._hs_dirty or self._out_entries or self._out_truncate is not None
            or self._out_snapshot or self._out_messages or self._out_early or self._broadcast_due
            or self._out_lost_tails or self._out_observations or self._next_committed_index() > self.applied_index
        )

    def ready(self) -> Ready:
        if self._broadcast_due:
            self._broadcast_due = False
            for peer in self.progress:
                self._send_append(peer)
        hard_state = None
        if self._hs_dirty:
            hard_state = HardState(self.term, self.voted_for, self.lost_tail_term,
                                   self.lost_tail_index, self.lost_tail_last_term)
        rd = Ready(
            hard_state=hard_state,
            snapshot=self._out_snapshot,
            restore=self._out_restore,
            truncate_from=self._out_truncate,
            entries=self._out_entries,
            messages=self._out_messages,
            early_messages=self._out_early,
            lost_tails=self._out_lost_tails,
            observations=self._out_observations,
            sync=self.is_voter,
        )
        check_consistent(rd)
        upto = self._next_committed_index()
        if upto > self.applied_index:
            rd.committed = self.log.slice(self.applied_index + 1, upto + 1)
            self.applied_index = upto
        self._hs_dirty = False
        self._out_entries, self._out_messages, self._out_early = [], [], []
        self._out_lost_tails, self._out_observations = [], []
        self._out_truncate, self._out_snapshot, self._out_restore = None, None, False
        return rd

    def advance(self, rd: Ready) -> None:
        """The caller has persisted, sent and applied `rd`."""
        if rd.snapshot is not None and rd.restore:
            self.stable_index = max(self.stable_index, rd.snapshot.meta.last_included_index)
        if rd.entries:
            last = rd.entries[-1]
            # Entries truncated after this Ready was taken are not stable.
            if self.log.term_at(last.index) == last.term:
                self.stable_index = max(self.stable_index, last.index)
        if self.role is Role.LEADER:
            self._maybe_commit()

    # Each message goes to the room that answers it.
    _HANDLERS: dict[type, Callable[[RaftNode, int, Any], None]] = {
        RequestVote: Elections._on_request_vote,
        RequestVoteResponse: Elections._on_vote_response,
        AppendEntries: Replication._on_append,
        AppendEntriesResponse: Replication._on_append_response,
        InstallSnapshot: Snapshots._on_install_snapshot,
        InstallSnapshotResponse: Snapshots._on_snapshot_response,
        TimeoutNow: Transfer._on_timeout_now,
    }
