"""What a leader knows of each follower's log (Figure 2: nextIndex, matchIndex).

A follower is in one of three states, as in etcd's raft:
PROBE: we do not know where its log ends; send one AppendEntries at a
  time and wait for the answer (or the next heartbeat) before the next.
REPLICATE: its log matched; stream AppendEntries optimistically, at most
  `max_inflight` unanswered at once, moving `next` ahead as we send.
SNAPSHOT: the entries it needs are compacted away; send InstallSnapshot
  chunks, one per round trip.
A lost message is noticed at the next heartbeat: a follower that made no
progress while messages were in flight drops back to PROBE from `match`.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field


class Mode(enum.Enum):
    PROBE = "probe"
    REPLICATE = "replicate"
    SNAPSHOT = "snapshot"


@dataclass
class Progress:
    next: int
    match: int = 0
    mode: Mode = Mode.PROBE
    paused: bool = False  # PROBE: one message out, wait
    inflight: deque[int] = field(default_factory=deque)  # last index of each AppendEntries out
    recent_active: bool = False  # heard from within this Check-Quorum period
    heard_at: int | None = None  # the leader's tick when it last heard from it (None: not yet asked)
    progressed: bool = False  # match moved since the last heartbeat
    idle_beats: int = 0  # heartbeats in a row with AppendEntries out and no progress
    quiet_beats: int = 0  # a learner: heartbeats in a row with nothing sent to it
    snapshot_index: int = 0  # SNAPSHOT: which snapshot we are sending
    snapshot_offset: int = 0  # SNAPSHOT: the next chunk's offset
    commit_sent: int = 0  # the highest leader_commit we told it
    sent: bool = False  # an AppendEntries went out since the last heartbeat
    # A learner promoted at this index acknowledged the entries before it
    # without fsync (Ready.sync): its match counts towards commit only once it
    # reaches the promotion entry, which it persisted -- with everything
    # before it -- as a voter.  A leader elected later needs no such mark: it
    # commits only entries of its own term, past every configuration entry
    # it was elected with (§5.4.2).
    counts_from: int = 0

    def probe(self, next_index: int) -> None:
        self.mode = Mode.PROBE
        self.next = max(next_index, self.match + 1)
        self.paused = False
        self.inflight.clear()

    def acknowledge(self, match: int) -> bool:
        """Record that the follower's log matches ours up to `match`; True
        if that is news."""
        while self.inflight and self.inflight[0] <= match:
            self.inflight.popleft()
        if match <= self.match:
            return False
        self.match = match
        self.next = max(self.next, match + 1)
        self.progressed = True
        return True
