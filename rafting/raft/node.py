"""One Raft server as a pure state machine (sans-I/O, after etcd-io/raft).

The caller feeds it `tick()`, `step(sender, message)`, `propose(data)` and
the membership and snapshot calls, then takes a `Ready` and, in this order:
  0. may send `early_messages` at once: a leader's AppendEntries promise
     nothing about its own disk, so it replicates while it writes (thesis
     §10.2.1) -- it counts itself towards a commit only once durable;
  1. persists `hard_state`, the `snapshot`, `truncate_from` and `entries`
     (one fsync covers them all);
  2. sends `messages` -- only now, since they promise what was persisted
     (a granted vote, an acknowledged entry, a candidate's own vote);
  3. restores its state machine from `snapshot` if `restore` is set, and
     applies `committed`.  Committed entries are always already durable
     here (index <= the stable index), so step 3 may run before or during
     step 1;
  4. calls `advance(ready)`.
Nothing in here reads a clock, a socket, a file or the global random: time
is ticks, randomness an injected `random.Random`.

Roles follow Figure 2 with Pre-Vote (a follower first asks whether it could
win, so a node that rejoins after a partition does not bump everyone's term)
and Check-Quorum (a leader that heard from no majority during a whole
election timeout steps down at its end -- at most two timeouts after the
cut; followers that hear from a leader ignore vote requests), both from Ongaro's thesis §9.6 and §6.2.

Membership changes are single-server changes (thesis §4.1): add a learner,
promote a learner to voter, remove a member.  A configuration takes effect
when it is appended, one change may be uncommitted at a time, and a new
leader makes no change before its term's first entry is committed (the fix
Ongaro posted in 2015 for the single-server bug).

A follower's log can lose entries it acknowledged (storage repaired a
damaged tail, or a power cut took writes with fsync off): the leader then
sees rejections below the match index it holds for it, believes them, and
re-replicates from the follower's real end, reporting it in
`Ready.lost_tails`.  A node whose storage lost *synced* records abstains
from elections until it has caught up with a later leader (`_abstaining`).

A proposal made on a follower is refused with `NotLeader`, which carries the
leader the follower knows of (if any); the caller retries there.
"""

from __future__ import annotations

import enum
import random
from dataclasses import dataclass, field

from rafting.raft import codec
from rafting.raft.log import RaftLog
from rafting.raft.messages import (
    AppendEntries,
    AppendEntriesResponse,
    ClusterConfig,
    Entry,
    EntryKind,
    HardState,
    InstallSnapshot,
    InstallSnapshotResponse,
    Message,
    RequestVote,
    RequestVoteResponse,
    Snapshot,
    SnapshotMeta,
    TimeoutNow,
)
from rafting.raft.progress import Mode, Progress
from rafting.raft.settings import RaftSettings


# What a leader may send before it has persisted: none of these promises
# anything about its own disk.
_EARLY = frozenset({AppendEntries, InstallSnapshot, TimeoutNow})


class Role(enum.Enum):
    FOLLOWER = "follower"
    PRE_CANDIDATE = "pre-candidate"
    CANDIDATE = "candidate"
    LEADER = "leader"


class NotLeader(Exception):
    """Only the leader takes proposals; `leader_hint` is whom to ask."""

    def __init__(self, leader_hint: int | None, reason: str = "not the leader") -> None:
        super().__init__(f"{reason} (leader: {leader_hint})")
        self.leader_hint = leader_hint


class EntryTooLarge(ValueError):
    """A proposal larger than `RaftSettings.max_entry_bytes`."""


class ConfigChangeRefused(Exception):
    """A membership change that cannot be made now, and why."""


@dataclass
class Ready:
    hard_state: HardState | None = None
    snapshot: Snapshot | None = None
    restore: bool = False  # the snapshot came from the leader: rebuild the state machine from it
    truncate_from: int | None = None
    entries: list[Entry] = field(default_factory=list)
    messages: list[tuple[int, Message]] = field(default_factory=list)
    committed: list[Entry] = field(default_factory=list)
    early_messages: list[tuple[int, Message]] = field(default_factory=list)
    # (follower, the match we believed, its real last index) for each follower
    # found to have lost entries it acknowledged: worth an event.
    lost_tails: list[tuple[int, int, int]] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(
            self.hard_state or self.snapshot or self.truncate_from is not None
            or self.entries or self.messages or self.committed or self.early_messages
            or self.lost_tails
        )


class RaftNode:
    def __init__(
        self,
        node_id: int,
        settings: RaftSettings,
        rng: random.Random,
        *,
        initial_config: ClusterConfig,
        hard_state: HardState = HardState(),
        snapshot: Snapshot | None = None,
        entries: list[Entry] = (),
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
        bootstrap = snapshot is None and not entries and hard_state.term == 0 and initial_config.voters
        if bootstrap:
            # Founders all write the same first entry, so a node that joins
            # later learns the founding membership from the log itself.
            self.log.append(Entry(1, 0, EntryKind.CONFIG, codec.encode_config_bytes(initial_config)))
        self._snapshot = snapshot
        self.term = hard_state.term
        self.voted_for = hard_state.voted_for
        self.lost_tail_term = hard_state.lost_tail_term
        self.role = Role.FOLLOWER
        self.leader_id: int | None = None
        self.commit_index = meta.last_included_index
        self.applied_index = meta.last_included_index
        self.stable_index = 0 if bootstrap else self.log.last_index
        self.election_elapsed = 0
        self.heartbeat_elapsed = 0
        self._timeout = 0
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
        self._broadcast_due = False
        self._commit_news = False
        if bootstrap:
            self._out_entries.append(self.log.entry(1))

    # --- what others read ---------------------------------------------------

    @property
    def config(self) -> ClusterConfig:
        return self.log.config

    @property
    def is_voter(self) -> bool:
        return self.id in self.config.voters

    def _abstaining(self) -> bool:
        """Lost-tail abstention, a simpler rule than Protocol-Aware Recovery's
        (Alagappan et al., FAST 2018): a node whose storage repaired damage
        to records it had synced -- so it may have acknowledged entries it no
        longer holds -- records its term R at that moment (`lost_tail_term`,
        persisted before the repair) and, until it has matched a leader of a
        term T > R up to an entry of term T, grants no vote or pre-vote and
        never campaigns.

        Why it is safe: an entry e it acknowledged and that was committed
        counting its acknowledgement was committed in some term C <= R (it
        acknowledged in its own term, which never exceeds R).  By Leader
        Completeness (§5.4.3) every leader of a term T > R >= C holds e, and
        e's term is at most C < T, so in that leader's log e precedes every
        entry of term T.  Matching the leader's log up to a term-T entry
        therefore gives this node e back; before that, its vote could elect
        a candidate lacking e (a majority for e may have needed it).  A
        leader of R itself is not enough: it may hold e beyond what it has
        sent.  The price: while a node abstains, the others must form a
        quorum without it -- at most a minority may abstain at once.  A torn
        write of records never synced sets nothing (nobody saw them)."""
        return self.lost_tail_term > 0

    def _may_campaign(self) -> bool:
        """A voter campaigns; so does a node whose own removal is appended
        but not committed -- otherwise a leader that dies right after
        replicating "remove X" only to X could leave nobody electable (the
        others need X's vote, and X's longer log refuses theirs).  Votes are
        still counted in the latest configuration.  A node that knows its
        removal is committed never campaigns (thesis §4.2.3)."""
        if self._abstaining():
            return False
        if self.is_voter:
            return True
        log = self.log
        return log.config_index > self.commit_index and self.id in log.config_at(log.config_index - 1).voters

    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def status(self) -> dict:
        return {
            "id": self.id,
            "role": self.role.value,
            "term": self.term,
            "leader": self.leader_id,
            "commit": self.commit_index,
            "applied": self.applied_index,
            "last_index": self.log.last_index,
            "lost_tail_term": self.lost_tail_term,
            "voters": sorted(self.config.voters),
            "learners": sorted(self.config.learners),
        }

    # --- driving ------------------------------------------------------------

    def tick(self) -> None:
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
            or self._out_lost_tails or self._next_committed_index() > self.applied_index
        )

    def ready(self) -> Ready:
        if self._broadcast_due:
            self._broadcast_due = False
            for peer in self.progress:
                self._send_append(peer)
        hard_state = None
        if self._hs_dirty:
            hard_state = HardState(self.term, self.voted_for, self.lost_tail_term)
        rd = Ready(
            hard_state=hard_state,
            snapshot=self._out_snapshot,
            restore=self._out_restore,
            truncate_from=self._out_truncate,
            entries=self._out_entries,
            messages=self._out_messages,
            early_messages=self._out_early,
            lost_tails=self._out_lost_tails,
        )
        _check_consistent(rd)
        upto = self._next_committed_index()
        if upto > self.applied_index:
            rd.committed = self.log.slice(self.applied_index + 1, upto + 1)
            self.applied_index = upto
        self._hs_dirty = False
        self._out_entries, self._out_messages, self._out_early = [], [], []
        self._out_lost_tails = []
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

    # --- snapshots and membership ------------------------------------------

    def compact(self, index: int, data: bytes) -> None:
        """The application's state machine as of applied `index` is `data`:
        drop the log up to it (§7).  The next Ready carries the snapshot to
        persist (with `restore` unset)."""
        if not self.log.snapshot_index < index <= self.applied_index:
            raise ValueError(f"can only snapshot applied entries beyond the last snapshot, not {index}")
        config = self.log.config_at(index)
        meta = SnapshotMeta(index, self.log.term_at(index), config)
        self._snapshot = Snapshot(meta, data)
        self.log.compact(meta)
        self._out_snapshot, self._out_restore = self._snapshot, False

    def snapshot_due(self) -> bool:
        """Whether the settings' policy asks the application for a snapshot
        (by applied entries since the last one, or by bytes of log held)."""
        s = self.settings
        return self.applied_index > self.log.snapshot_index and (
            self.applied_index - self.log.snapshot_index >= s.snapshot_entries
            or self.log.data_bytes >= s.snapshot_log_bytes
        )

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

    @property
    def term_started(self) -> bool:
        """A leader whose term has begun: an entry of its own term (the
        no-op it appends on election) is committed, so its commit index is
        final and proposals made now follow everything committed before."""
        return self.role is Role.LEADER and self.log.term_at(self.commit_index) == self.term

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

    def leader_unreachable(self) -> None:
        """The transport saw the leader's connection drop (its process died):
        forget the leader -- so this node no longer refuses votes for it --
        and campaign after a short random delay instead of a whole election
        timeout.  The delay, up to two heartbeats, keeps the followers that
        all noticed at once from splitting the vote."""
        if self.role is not Role.FOLLOWER or self.leader_id is None:
            return
        self.leader_id = None
        if self._may_campaign():
            delay = self.rng.randrange(1, 2 * self.settings.heartbeat_ticks + 1)
            self.election_elapsed = max(0, self._timeout - delay)

    # --- internals: terms and roles ----------------------------------------

    def _reset_timeout(self) -> None:
        s = self.settings
        self._timeout = self.rng.randrange(s.election_ticks_min, s.election_ticks_max)

    def _in_lease(self) -> bool:
        return (
            self.settings.check_quorum
            and self.leader_id is not None
            and self.election_elapsed < self.settings.election_ticks_min
        )

    def _accept_higher_term(self, sender: int, message: Message) -> bool:
        """Figure 2, all servers: "If RPC request or response contains term T
        > currentTerm: set currentTerm = T, convert to follower" -- except
        for pre-votes, which change no one's term, and for vote requests
        that arrive while we hear from a live leader (thesis §4.2.3)."""
        if isinstance(message, RequestVote):
            if self._in_lease() and not message.transfer:
                return False
            if message.pre_vote:
                return True
        if isinstance(message, RequestVoteResponse) and message.pre_vote and message.vote_granted:
            return True
        leader = sender if isinstance(message, (AppendEntries, InstallSnapshot, TimeoutNow)) else None
        self._become_follower(message.term, leader)
        return True

    def _answer_stale(self, sender: int, message: Message) -> None:
        """A message from an older term: tell the sender our term so it steps
        down; responses from older terms are dropped."""
        if isinstance(message, (AppendEntries, InstallSnapshot)):
            self._send(sender, AppendEntriesResponse(self.term, False))
        elif isinstance(message, RequestVote):
            self._send(sender, RequestVoteResponse(self.term, False, message.pre_vote))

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

    def _campaign(self, pre_vote: bool, transfer: bool = False) -> None:
        """§5.2: "increment currentTerm, vote for self, reset election timer,
        send RequestVote RPCs to all other servers" -- after a Pre-Vote round
        that asks for term + 1 without taking it."""
        self.election_elapsed = 0
        self._reset_timeout()
        self.leader_id = None
        if pre_vote:
            self.role = Role.PRE_CANDIDATE
            term = self.term + 1
        else:
            self.role = Role.CANDIDATE
            self._set_term(self.term + 1)
            self.voted_for = self.id
            self._hs_dirty = True
            term = self.term
        self._votes = {self.id: True}
        if self._tally() is True:
            self._win_round()
            return
        for peer in self.config.voters - {self.id}:
            self._send(peer, RequestVote(term, self.id, self.log.last_index, self.log.last_term, pre_vote, transfer))

    def _tally(self) -> bool | None:
        voters = self.config.voters
        granted = sum(1 for v, ok in self._votes.items() if ok and v in voters)
        refused = sum(1 for v, ok in self._votes.items() if not ok and v in voters)
        if granted >= self.config.quorum():
            return True
        if refused > len(voters) - self.config.quorum():
            return False
        return None

    def _win_round(self) -> None:
        if self.role is Role.PRE_CANDIDATE:
            self._campaign(pre_vote=False)
        else:
            self._become_leader()

    def _become_leader(self) -> None:
        self.role = Role.LEADER
        self.leader_id = self.id
        self.heartbeat_elapsed = 0
        self.election_elapsed = 0
        self.transfer_target = None
        self.progress = {
            peer: Progress(next=self.log.last_index + 1) for peer in self.config.members - {self.id}
        }
        # §5.4.2 / §8: a no-op of the new term lets earlier entries commit.
        self._append(EntryKind.NOOP, b"")

    # --- internals: the leader ----------------------------------------------

    def _tick_leader(self) -> None:
        if self._commit_news:
            # Tell followers with nothing else coming that the commit moved,
            # so they apply within a tick of the leader.  Waiting for the tick
            # lets the next AppendEntries carry it instead, under load.
            self._commit_news = False
            last = self.log.last_index
            for peer, pr in self.progress.items():
                if (pr.mode is Mode.REPLICATE and pr.next > last and not pr.inflight
                        and pr.commit_sent < min(self.commit_index, pr.match)):
                    self._tell_commit(peer, pr)
        self.heartbeat_elapsed += 1
        self.election_elapsed += 1
        if self.transfer_target is not None:
            self._transfer_elapsed += 1
            if self._transfer_elapsed >= self.settings.election_ticks_min:
                self.transfer_target = None
        if self.election_elapsed >= self.settings.election_ticks_min:
            self.election_elapsed = 0
            if self.settings.check_quorum and not self._quorum_active():
                self._become_follower(self.term, None)
                return
        if self.heartbeat_elapsed >= self.settings.heartbeat_ticks:
            self.heartbeat_elapsed = 0
            learners = self.config.learners
            for peer, pr in self.progress.items():
                if pr.mode is Mode.REPLICATE and pr.inflight and not pr.progressed:
                    pr.probe(pr.match + 1)  # a message was lost: resend from what we know
                elif pr.sent and peer in learners and pr.mode is Mode.REPLICATE:
                    # A learner never campaigns, so a heartbeat only tells it the
                    # commit index -- which what we sent it this period already did.
                    pr.sent = pr.progressed = False
                    continue
                pr.progressed = False
                pr.paused = False
                self._send_append(peer, heartbeat=True)
                pr.sent = False

    def _quorum_active(self) -> bool:
        voters = self.config.voters
        active = sum(1 for p, pr in self.progress.items() if p in voters and pr.recent_active)
        active += self.id in voters
        for pr in self.progress.values():
            pr.recent_active = False
        return active >= self.config.quorum()

    def _propose(self, kind: EntryKind, data: bytes) -> int:
        if self.role is not Role.LEADER:
            raise NotLeader(self.leader_id)
        if self.transfer_target is not None:
            raise NotLeader(self.transfer_target, "leadership is being transferred")
        return self._append(kind, data)

    def _append(self, kind: EntryKind, data: bytes) -> int:
        entry = Entry(self.log.last_index + 1, self.term, kind, data)
        self.log.append(entry)
        self._out_entries.append(entry)
        if kind is EntryKind.CONFIG:
            self._reconcile_progress()
        self._broadcast_due = True
        self._maybe_commit()
        return entry.index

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

    def _maybe_commit(self) -> None:
        """§5.3/§5.4.2: the highest index stored on a majority of voters is
        committed -- if it is of the current term (Figure 8)."""
        voters = self.config.voters
        matches = [pr.match for p, pr in self.progress.items() if p in voters]
        if self.id in voters:
            matches.append(self.stable_index)  # count ourselves only once durable
        if len(matches) < self.config.quorum():
            return
        matches.sort(reverse=True)
        candidate = matches[self.config.quorum() - 1]
        if candidate <= self.commit_index:
            return
        if self.log.term_at(candidate) != self.term:
            return
        self._set_commit(candidate)
        self._commit_news = True
        if self.id not in self.config.voters and self.log.config_index <= self.commit_index:
            # Our own removal is committed: hand over to the most up-to-date voter.
            target = max(self.progress, key=lambda p: self.progress[p].match if p in voters else -1, default=None)
            if target in voters:
                self._send(target, TimeoutNow(self.term, self.id))
            self._become_follower(self.term, None)

    def _set_commit(self, index: int) -> None:
        self.commit_index = index

    def _next_committed_index(self) -> int:
        return min(self.commit_index, self.stable_index)

    def _send(self, peer: int, message: Message) -> None:
        if self.role is Role.LEADER and type(message) in _EARLY:
            self._out_early.append((peer, message))
        else:
            self._out_messages.append((peer, message))

    def _send_append(self, peer: int, heartbeat: bool = False) -> None:
        pr = self.progress[peer]
        if pr.mode is Mode.SNAPSHOT or pr.next <= self.log.snapshot_index:
            self._send_snapshot_chunk(peer, pr, resend=heartbeat)
            return
        last = self.log.last_index
        if pr.mode is Mode.PROBE and pr.paused and not heartbeat:
            return
        if pr.mode is Mode.REPLICATE and len(pr.inflight) >= self.settings.max_inflight and not heartbeat:
            return
        if pr.next > last + 1:
            pr.next = last + 1
        if not heartbeat and pr.mode is Mode.REPLICATE and pr.next > last:
            return
        if heartbeat and pr.mode is Mode.REPLICATE and (pr.inflight or pr.next > last):
            # A bare heartbeat at what the follower surely has.
            self._tell_commit(peer, pr)
            return
        prev = pr.next - 1
        entries = self._batch(pr.next, last)
        self._send(peer, AppendEntries(
            self.term, self.id, prev, self.log.term_at(prev), tuple(entries), self.commit_index))
        pr.sent = True
        pr.commit_sent = max(pr.commit_sent, min(self.commit_index, prev + len(entries)))
        if pr.mode is Mode.PROBE:
            pr.paused = True
        elif entries:
            pr.next = entries[-1].index + 1
            pr.inflight.append(entries[-1].index)
        if pr.mode is Mode.REPLICATE and pr.next <= last and len(pr.inflight) < self.settings.max_inflight:
            self._send_append(peer)

    def _tell_commit(self, peer: int, pr: Progress) -> None:
        """A bare heartbeat at what the follower surely has, carrying the
        commit index as far as that goes."""
        prev = max(pr.match, self.log.snapshot_index)
        commit = min(self.commit_index, prev)
        self._send(peer, AppendEntries(self.term, self.id, prev, self.log.term_at(prev), (), commit))
        pr.commit_sent = max(pr.commit_sent, commit)
        pr.sent = True

    def _batch(self, start: int, last: int) -> list[Entry]:
        s = self.settings
        entries = self.log.slice(start, min(last, start + s.max_entries_per_message - 1) + 1)
        size = 0
        for n, entry in enumerate(entries):
            size += len(entry.data)
            if size > s.max_bytes_per_message and n > 0:
                return entries[:n]
        return entries

    def _send_snapshot_chunk(self, peer: int, pr: Progress, resend: bool = False) -> None:
        snap = self._snapshot
        if pr.mode is not Mode.SNAPSHOT or pr.snapshot_index != snap.meta.last_included_index:
            pr.mode = Mode.SNAPSHOT
            pr.inflight.clear()
            pr.snapshot_index = snap.meta.last_included_index
            pr.snapshot_offset = 0
        elif pr.paused and not resend:
            return
        size = self.settings.snapshot_chunk_bytes
        offset = pr.snapshot_offset
        chunk = snap.data[offset : offset + size]
        meta = snap.meta
        self._send(peer, InstallSnapshot(
            self.term, self.id, meta.last_included_index, meta.last_included_term, meta.config,
            offset, chunk, offset + len(chunk) >= len(snap.data)))
        pr.paused = True

    def _on_append_response(self, sender: int, msg: AppendEntriesResponse) -> None:
        pr = self.progress.get(sender)
        if self.role is not Role.LEADER or pr is None:
            return
        pr.recent_active = True
        if msg.success:
            if pr.acknowledge(msg.match_index):
                if pr.mode is Mode.PROBE:
                    pr.mode = Mode.REPLICATE
                    pr.paused = False
                self._maybe_commit()
                if self.role is not Role.LEADER:
                    return
            elif pr.mode is Mode.PROBE:
                pr.paused = False
            if pr.mode is Mode.SNAPSHOT:
                return
            if sender == self.transfer_target and pr.match == self.log.last_index:
                self._send(sender, TimeoutNow(self.term, self.id))
            if pr.next <= self.log.last_index:
                self._send_append(sender)
            elif pr.commit_sent < min(self.commit_index, pr.match):
                self._commit_news = True  # it answered after the commit moved: tell it at the next tick
            return
        if pr.mode is Mode.SNAPSHOT:
            return
        if msg.conflict_term == 0 and msg.conflict_index - 1 < pr.match <= msg.match_index:
            # Its log ends below what it acknowledged, answering a message
            # sent at or above that: it lost its tail (storage repaired a
            # damaged record, or a power cut took unsynced writes).  Believe
            # its real last index, which we matched before, and re-replicate
            # from there -- else the rule below would ignore it for ever.
            last = msg.conflict_index - 1
            self._out_lost_tails.append((sender, pr.match, last))
            pr.match = last
            pr.commit_sent = min(pr.commit_sent, last)
            pr.probe(last + 1)
            self._send_append(sender)
            return
        if msg.match_index <= pr.match:
            return  # stale: we already know it has more than that
        if pr.mode is Mode.PROBE and msg.match_index != pr.next - 1:
            return  # an answer to an older probe
        # §5.3 fast backtracking: skip the follower's whole conflicting term.
        if msg.conflict_term == 0:
            nxt = msg.conflict_index
        else:
            ours = self.log.last_index_of_term(msg.conflict_term)
            nxt = ours + 1 if ours is not None else msg.conflict_index
        pr.probe(min(nxt, msg.match_index))
        self._send_append(sender)

    def _on_snapshot_response(self, sender: int, msg: InstallSnapshotResponse) -> None:
        pr = self.progress.get(sender)
        if self.role is not Role.LEADER or pr is None:
            return
        pr.recent_active = True
        if msg.match_index:
            pr.acknowledge(msg.match_index)
            pr.probe(pr.match + 1)
            self._send_append(sender)
            return
        if pr.mode is Mode.SNAPSHOT:
            pr.snapshot_offset = msg.next_offset
            pr.paused = False
            self._send_snapshot_chunk(sender, pr)

    # --- internals: followers and candidates --------------------------------

    def _on_request_vote(self, sender: int, msg: RequestVote) -> None:
        """Figure 2 RequestVote receiver: grant if we have not voted for
        another in this term and the candidate's log is at least as up to
        date as ours (§5.4.1).  A pre-vote is answered as the vote would be
        (for the term asked), but changes nothing here."""
        log_ok = self.log.is_up_to_date(msg.last_log_index, msg.last_log_term)
        if msg.pre_vote:
            grant = log_ok and msg.term > self.term and not self._in_lease() and not self._abstaining()
            self._send(sender, RequestVoteResponse(msg.term if grant else self.term, grant, True))
            return
        grant = log_ok and self.voted_for in (None, msg.candidate_id) and not self._abstaining()
        if grant:
            self.voted_for = msg.candidate_id
            self._hs_dirty = True
            self.election_elapsed = 0
        self._send(sender, RequestVoteResponse(self.term, grant))

    def _on_vote_response(self, sender: int, msg: RequestVoteResponse) -> None:
        expected = Role.PRE_CANDIDATE if msg.pre_vote else Role.CANDIDATE
        if self.role is not expected:
            return
        if msg.pre_vote and msg.vote_granted and msg.term != self.term + 1:
            return  # a grant from an earlier round
        self._votes[sender] = msg.vote_granted
        outcome = self._tally()
        if outcome is True:
            self._win_round()
        elif outcome is False:
            self._become_follower(self.term, None)

    def _hear_from_leader(self, leader: int) -> None:
        if self.role is not Role.FOLLOWER:
            self._become_follower(self.term, leader)  # §5.2: a candidate meets the leader
        self.leader_id = leader
        self.election_elapsed = 0

    def _on_append(self, sender: int, msg: AppendEntries) -> None:
        """Figure 2 AppendEntries receiver."""
        if self.role is Role.LEADER:
            return  # impossible: one leader per term
        self._hear_from_leader(sender)
        prev, prev_term, entries = msg.prev_log_index, msg.prev_log_term, msg.entries
        if prev < self.log.snapshot_index:
            # Everything up to our snapshot is committed, so it matches.
            skip = self.log.snapshot_index - prev
            if skip >= len(entries):
                self._send(sender, AppendEntriesResponse(self.term, True, self.log.snapshot_index))
                return
            prev, prev_term, entries = self.log.snapshot_index, self.log.snapshot_term, entries[skip:]
        # 2. Reply false if log doesn't contain an entry at prevLogIndex whose term matches.
        ours = self.log.term_at(prev)
        if ours != prev_term:
            if ours is None:
                hint = AppendEntriesResponse(self.term, False, prev, 0, self.log.last_index + 1)
            else:
                hint = AppendEntriesResponse(self.term, False, prev, ours, self.log.first_index_of_term(prev))
            self._send(sender, hint)
            return
        # 3./4. Delete a conflicting entry and all that follow; append new ones.
        for n, entry in enumerate(entries):
            existing = self.log.term_at(entry.index)
            if existing == entry.term:
                continue
            if existing is not None:
                self._truncate(entry.index)
            for new in entries[n:]:
                if new.index == self.log.last_index + 1:
                    self.log.append(new)
                    self._out_entries.append(new)
            break
        # 5. commitIndex = min(leaderCommit, index of last new entry).
        last_new = prev + len(entries)
        if msg.leader_commit > self.commit_index:
            upto = min(msg.leader_commit, last_new)
            if upto > self.commit_index:
                self._set_commit(upto)
        if self.lost_tail_term and self.term > self.lost_tail_term and self.log.term_at(last_new) == self.term:
            # Matched a leader of a later term up to one of its own entries:
            # we hold every entry we may have helped commit (see _abstaining).
            self.lost_tail_term = 0
            self._hs_dirty = True
        self._send(sender, AppendEntriesResponse(self.term, True, last_new))

    def _truncate(self, index: int) -> None:
        self.log.truncate_from(index)
        self.stable_index = min(self.stable_index, index - 1)
        self._out_entries = [e for e in self._out_entries if e.index < index]
        if self._out_truncate is None or index < self._out_truncate:
            self._out_truncate = index

    def _on_install_snapshot(self, sender: int, msg: InstallSnapshot) -> None:
        """§7 InstallSnapshot receiver, chunk by chunk."""
        if self.role is Role.LEADER:
            return
        self._hear_from_leader(sender)
        index, term = msg.last_included_index, msg.last_included_term
        if index <= self.commit_index:
            # We already have all of it; nothing to install.
            self._send(sender, InstallSnapshotResponse(self.term, 0, self.commit_index))
            return
        buf = self._incoming_snapshot
        if msg.offset == 0:
            buf = self._incoming_snapshot = (index, term, bytearray())
        if buf is None or buf[:2] != (index, term) or msg.offset != len(buf[2]):
            have = len(buf[2]) if buf is not None and buf[:2] == (index, term) else 0
            self._send(sender, InstallSnapshotResponse(self.term, have))
            return
        buf[2].extend(msg.data)
        if not msg.done:
            self._send(sender, InstallSnapshotResponse(self.term, len(buf[2])))
            return
        self._incoming_snapshot = None
        snap = Snapshot(SnapshotMeta(index, term, msg.config), bytes(buf[2]))
        # The Ready says: save the snapshot (which drops the log up to it),
        # then truncate, then append.  §7: keep the entries after it only if
        # our log holds its last entry with the same term.
        if self.log.term_at(index) == term:
            self._out_entries = [e for e in self._out_entries if e.index > index]
            if self._out_truncate is not None and self._out_truncate <= index:
                # This batch also truncated at t <= index (a new leader's
                # suffix, then its snapshot, in one Ready): the disk still
                # holds the old entry at `index`, so saving the snapshot
                # discards its whole log; what remains to drop starts after
                # the snapshot.  Truncating at t would cut into it.
                self._out_truncate = index + 1
        else:
            self._out_entries = []
            self._out_truncate = index + 1
            self.stable_index = index
        self.log.compact(snap.meta)
        self._snapshot = snap
        self._out_snapshot, self._out_restore = snap, True
        self._set_commit(index)
        self.applied_index = index
        self._send(sender, InstallSnapshotResponse(self.term, len(snap.data), index))

    def _on_timeout_now(self, sender: int, msg: TimeoutNow) -> None:
        if self.role is Role.LEADER or not self._may_campaign():
            return
        self.leader_id = sender
        self._campaign(pre_vote=False, transfer=True)

    _HANDLERS = {
        RequestVote: _on_request_vote,
        RequestVoteResponse: _on_vote_response,
        AppendEntries: _on_append,
        AppendEntriesResponse: _on_append_response,
        InstallSnapshot: _on_install_snapshot,
        InstallSnapshotResponse: _on_snapshot_response,
        TimeoutNow: _on_timeout_now,
    }


def _check_consistent(rd: Ready) -> None:
    """A Ready is one instruction to storage: its parts must fit together in
    the order snapshot, truncate, append (issue 9: a truncation inside the
    snapshot it also handed out wedged a node).  A contradiction is a bug in
    this module; refuse to hand it out."""
    floor = rd.snapshot.meta.last_included_index if rd.snapshot is not None else None
    if floor is not None and rd.truncate_from is not None and rd.truncate_from <= floor:
        raise AssertionError(f"Ready truncates at {rd.truncate_from}, inside its snapshot through {floor}")
    entries = rd.entries
    if entries:
        first = entries[0].index
        if floor is not None and first <= floor:
            raise AssertionError(f"Ready appends entry {first}, inside its snapshot through {floor}")
        if rd.truncate_from is not None and first > rd.truncate_from:
            raise AssertionError(f"Ready truncates at {rd.truncate_from} but appends from {first}")
        for before, after in zip(entries, entries[1:]):
            if after.index != before.index + 1:
                raise AssertionError(f"Ready appends entry {after.index} after {before.index}")
