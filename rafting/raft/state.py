"""What one Raft server holds, and the few steps every room of the core takes.

`NodeState` is the common base of the core's rooms (elections, replication,
snapshots, membership, transfer, lost tails; `RaftNode` in node.py is all of
them).  It holds Figure 2's state -- persistent `term` and `voted_for` (plus
the `lost_tail_*` fields, see lost_tail.py), volatile `commit_index` and
`applied_index`, the leader's `progress` (nextIndex/matchIndex) -- the
timers counted in ticks, and the outbox of the next `Ready`.  It starts a
server from what storage recovered.

Its own steps are the ones every room needs: send a message (into the
outbox), take a new term, fall back to follower, move the commit index.
What one room asks of another is declared at the bottom, for the type
checker only: those are the doors between the rooms, and mypy --strict
checks that every room keeps to them.
"""

from __future__ import annotations

import enum
import random
from collections.abc import Sequence
from typing import TYPE_CHECKING

from rafting.raft import codec
from rafting.raft.detector import SilenceDetector
from rafting.raft.log import RaftLog
from rafting.raft.messages import (
    AppendEntriesResponse,
    ClusterConfig,
    Entry,
    EntryKind,
    HardState,
    Message,
    RequestVote,
    Snapshot,
    SnapshotMeta,
)
from rafting.raft.observations import Observation
from rafting.raft.progress import Progress
from rafting.raft.ready import EARLY
from rafting.raft.settings import RaftSettings


class Role(enum.Enum):
    FOLLOWER = "follower"
    PRE_CANDIDATE = "pre-candidate"
    CANDIDATE = "candidate"
    LEADER = "leader"


class NodeState:
    def __init__(
        self,
        node_id: int,
        settings: RaftSettings,
        rng: random.Random,
        *,
        initial_config: ClusterConfig,
        hard_state: HardState = HardState(),
        snapshot: Snapshot | None = None,
        entries: Sequence[Entry] = (),
    ) -> None:
        """Start (or restart) from what storage recovered.  `initial_config`
        is the bootstrap configuration, used when there is no snapshot: the
        founding members agree on it; a node that will join later starts
        with an empty one and learns its membership from the leader."""
        self.id = node_id
        self.settings = settings
        self.rng = rng
        meta = snapshot.meta if snapshot else SnapshotMeta(0, 0, ClusterConfig(frozenset()))
        self.log = RaftLog(meta, list(entries), codec.decode_config_bytes)
        bootstrap = bool(snapshot is None and not entries and hard_state.term == 0 and initial_config.voters)
        if bootstrap:
            # Founders all write the same first entry, so a node that joins
            # later learns the founding membership from the log itself.
            self.log.append(Entry(1, 0, EntryKind.CONFIG, codec.encode_config_bytes(initial_config)))
        self._snapshot = snapshot
        self.term = hard_state.term
        self.voted_for = hard_state.voted_for
        self.lost_tail_term = hard_state.lost_tail_term
        self.lost_tail_index = hard_state.lost_tail_index
        self.lost_tail_last_term = hard_state.lost_tail_last_term
        self.role = Role.FOLLOWER
        self.leader_id: int | None = None
        self.commit_index = meta.last_included_index
        self.applied_index = meta.last_included_index
        self.stable_index = 0 if bootstrap else self.log.last_index
        self.now = 0  # ticks since this node started: the detector's clock
        self.election_elapsed = 0
        self.heartbeat_elapsed = 0
        self.detector = SilenceDetector(settings.detector_window, settings.detector_phi)
        self._timeout = 0
        self._spread = 0
        self._reset_timeout()
        self._votes: dict[int, bool] = {}
        self.progress: dict[int, Progress] = {}
        self.transfer_target: int | None = None
        self._transfer_elapsed = 0
        self._incoming_snapshot: tuple[int, int, bytearray] | None = None
        # What the next Ready carries.
        self._hs_dirty = False
        self._out_entries: list[Entry] = []
        self._out_truncate: int | None = None
        self._out_snapshot: Snapshot | None = None
        self._out_restore = False
        self._out_messages: list[tuple[int, Message]] = []
        self._out_early: list[tuple[int, Message]] = []
        self._out_lost_tails: list[tuple[int, int, int]] = []
        self._out_observations: list[Observation] = []  # observations.py: what a person would want told
        self._broadcast_due = False
        self._commit_news = False
        if bootstrap:
            self._out_entries.append(self.log.entry(1))

    @property
    def config(self) -> ClusterConfig:
        return self.log.config

    @property
    def is_voter(self) -> bool:
        return self.id in self.config.voters

    # --- the steps every room takes ----------------------------------------

    def _send(self, peer: int, message: Message) -> None:
        if self.role is Role.LEADER and type(message) in EARLY:
            self._out_early.append((peer, message))
        else:
            self._out_messages.append((peer, message))

    def _observe(self, observation: Observation) -> None:
        self._out_observations.append(observation)

    def _reset_timeout(self) -> None:
        """§5.2's randomized timeout in [election_ticks_min,
        election_ticks_max): with no leader to judge (a candidate, a node
        that just started or lost its leader) the wide spread keeps split
        votes rare.  The adaptive timeout draws its own spread too, for the
        next leader this node follows."""
        s = self.settings
        self._timeout = self.rng.randrange(s.election_ticks_min, s.election_ticks_max)
        if s.adaptive_timeout:
            self._spread = self.rng.randrange(s.spread_ticks)

    def _adapt_timeout(self, leader: int) -> None:
        """The leader was heard: judge its next silence by its history
        (detector.py) -- no sooner than the floor, election_ticks_min (so
        no follower suspects a leader while another still honours its
        lease), below the ceiling, election_ticks_max, with this node's
        random spread on top so that the followers of a stopped leader
        campaign one after another, not together."""
        s = self.settings
        self.detector.heard(self.term, leader, self.now)
        if not s.adaptive_timeout:
            return
        patience = self.detector.patience()
        if patience is None:
            return
        base = min(max(patience, s.election_ticks_min), s.election_ticks_max - s.spread_ticks)
        self._timeout = base + self._spread

    def _set_term(self, term: int) -> None:
        if term != self.term:
            self.term = term
            self.voted_for = None
            self._hs_dirty = True

    def _become_follower(self, term: int, leader: int | None) -> None:
        self._set_term(term)
        self.role = Role.FOLLOWER
        self.leader_id = leader
        self.progress = {}
        self.transfer_target = None
        self.election_elapsed = 0
        self._reset_timeout()

    def _set_commit(self, index: int) -> None:
        self.commit_index = index

    def _next_committed_index(self) -> int:
        return min(self.commit_index, self.stable_index)

    # --- the doors between the rooms (for the type checker) ----------------

    if TYPE_CHECKING:
        # elections.py
        def _may_campaign(self) -> bool: ...
        def _campaign(self, pre_vote: bool, transfer: bool = False) -> None: ...
        def _quorum_active(self) -> bool: ...
        def _quorum_heard(self) -> bool: ...
        # replication.py
        def _propose(self, kind: EntryKind, data: bytes) -> int: ...
        def _append(self, kind: EntryKind, data: bytes) -> int: ...
        def _maybe_commit(self) -> None: ...
        def _send_append(self, peer: int, heartbeat: bool = False) -> None: ...
        def _hear_from_leader(self, leader: int) -> None: ...
        # snapshots.py
        def _send_snapshot_chunk(self, peer: int, pr: Progress, resend: bool = False) -> None: ...
        # membership.py
        def _reconcile_progress(self) -> None: ...
        def _hand_over_if_removed(self, voters: frozenset[int]) -> None: ...
        # transfer.py
        def _tick_transfer(self) -> None: ...
        def _transfer_if_caught_up(self, peer: int) -> None: ...
        # lost_tail.py
        def _abstaining(self) -> bool: ...
        def _vote_allowed(self, msg: RequestVote) -> bool: ...
        def _believe_lost_tail(self, sender: int, pr: Progress, msg: AppendEntriesResponse) -> bool: ...
        def _end_abstention_if_caught_up(self, last_new: int) -> None: ...
