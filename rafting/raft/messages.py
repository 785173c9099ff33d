"""The vocabulary of the Raft core: log entries, durable state, and the RPCs.

Every message is a small frozen dataclass named after the RPC of the Raft
paper (Figure 2, §6 and §7 of Ongaro & Ousterhout, and the Pre-Vote /
leadership-transfer extensions of Ongaro's thesis §3.10, §9.6), with the
paper's field names.  The sender of a message is not a field: the transport
knows who it talks to (from its handshake), and the core is told
`step(sender, message)`.  How these classes travel as bytes is the business
of the wire codec outside the core (`rafting.raft_wire`) and of nothing
else; the core itself owns only the bytes of a CONFIG entry
(`rafting.raft.codec`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class EntryKind(enum.IntEnum):
    """What a log entry carries.  The core reads NOOP and CONFIG entries; it
    never looks inside NORMAL ones (the application's commands)."""

    NORMAL = 0
    NOOP = 1  # appended by every new leader at the start of its term (§5.4.2, §8)
    CONFIG = 2  # a membership configuration (§6); takes effect when appended


@dataclass(frozen=True, slots=True)
class Entry:
    index: int
    term: int
    kind: EntryKind = EntryKind.NORMAL
    data: bytes = b""


@dataclass(frozen=True, slots=True)
class ClusterConfig:
    """Who votes and who only listens.  Learners receive the log but count
    towards no quorum and never campaign."""

    voters: frozenset[int]
    learners: frozenset[int] = frozenset()
    addresses: tuple[tuple[int, str], ...] = ()
    """(id, "host:port") of the members whose address travels with the
    configuration (a node that joined from a new host).  Opaque to the core:
    it only keeps them with their members; the shell dials them."""

    @property
    def members(self) -> frozenset[int]:
        return self.voters | self.learners

    def address_of(self, node_id: int) -> str | None:
        return dict(self.addresses).get(node_id)

    def changed(self, voters: frozenset[int], learners: frozenset[int],
                address: tuple[int, str] | None = None) -> "ClusterConfig":
        """The next configuration (§6): these voters and learners, keeping the
        addresses of the members that remain, plus `address` if given."""
        kept = dict(self.addresses)
        if address is not None:
            kept[address[0]] = address[1]
        members = voters | learners
        return ClusterConfig(voters, learners, tuple(sorted((i, a) for i, a in kept.items() if i in members)))

    def quorum(self) -> int:
        return len(self.voters) // 2 + 1


@dataclass(frozen=True, slots=True)
class HardState:
    """What a server must persist before it answers anyone (Figure 2:
    "Persistent state on all servers: currentTerm, votedFor")."""

    term: int = 0
    voted_for: int | None = None
    # Not in Figure 2: the term at which this server found entries it may
    # have acknowledged missing from its own log (storage repaired a damaged
    # tail of synced records); 0 if none.  While set it never campaigns and
    # votes only for a log at least as up to date as the one it lost -- see
    # rafting/raft/lost_tail.py for the rule and why it is safe.
    lost_tail_term: int = 0
    # How far the lost log reached: the index and term of the last entry it
    # had synced before the loss (0, 0 when storage could not tell).
    lost_tail_index: int = 0
    lost_tail_last_term: int = 0


@dataclass(frozen=True, slots=True)
class SnapshotMeta:
    """The last entry a snapshot replaces, and the configuration as of it (§7)."""

    last_included_index: int = 0
    last_included_term: int = 0
    config: ClusterConfig = field(default_factory=lambda: ClusterConfig(frozenset()))


@dataclass(frozen=True, slots=True)
class Snapshot:
    meta: SnapshotMeta
    data: bytes = b""


# --- RPCs -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RequestVote:
    """Figure 2 RequestVote, plus two flags: `pre_vote` asks "would you vote
    for me?" without anyone changing term (thesis §9.6), and `transfer` marks
    an election started by TimeoutNow, which may interrupt a live leader's
    lease (thesis §3.10)."""

    term: int
    candidate_id: int
    last_log_index: int
    last_log_term: int
    pre_vote: bool = False
    transfer: bool = False


@dataclass(frozen=True, slots=True)
class RequestVoteResponse:
    term: int
    vote_granted: bool
    pre_vote: bool = False


@dataclass(frozen=True, slots=True)
class AppendEntries:
    term: int
    leader_id: int
    prev_log_index: int
    prev_log_term: int
    entries: tuple[Entry, ...]
    leader_commit: int


@dataclass(frozen=True, slots=True)
class AppendEntriesResponse:
    """On success, `match_index` is the last index the follower now shares
    with the leader; on failure it is the `prev_log_index` it could not
    match (so the leader can tell a stale rejection).  On a conflict the follower names the term of its
    conflicting entry and the first index it holds of that term, so the
    leader skips a whole term per round trip (§5.3, "fast backtracking");
    `conflict_term` is 0 when the follower's log is simply too short, and
    `conflict_index` is then its last index + 1."""

    term: int
    success: bool
    match_index: int = 0
    conflict_term: int = 0
    conflict_index: int = 0


@dataclass(frozen=True, slots=True)
class InstallSnapshot:
    """§7: one chunk of a snapshot.  `offset` is where `data` goes; `done`
    marks the last chunk."""

    term: int
    leader_id: int
    last_included_index: int
    last_included_term: int
    config: ClusterConfig
    offset: int
    data: bytes
    done: bool


@dataclass(frozen=True, slots=True)
class InstallSnapshotResponse:
    """`next_offset` is the offset of the next chunk the follower expects;
    after the last chunk it is the snapshot's size and `match_index` is the
    snapshot's last included index."""

    term: int
    next_offset: int
    match_index: int = 0


@dataclass(frozen=True, slots=True)
class TimeoutNow:
    """Leadership transfer (thesis §3.10): "start an election now"."""

    term: int
    leader_id: int


Message = (
    RequestVote
    | RequestVoteResponse
    | AppendEntries
    | AppendEntriesResponse
    | InstallSnapshot
    | InstallSnapshotResponse
    | TimeoutNow
)
