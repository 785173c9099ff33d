"""The node-wide bound on outgoing memory: every peer's queue together.

Each peer's queue is bounded on its own (peer_link.py: `queue_messages`,
`queue_bytes`), but a leader of a hundred agents has ninety-nine of them,
and ninety-nine full queues to starved learners would be ~6 GiB.  So the
queues also share one budget, `NetSettings.queue_bytes_total`.

Policy.  When queueing a message takes the node's total past the budget,
messages are dropped -- oldest first -- from the queue of the peer with the
most bytes waiting among the peers named `shed_first` (the node's Raft
learners: they count towards no quorum), until the total is back within
the budget, then from the next fullest; only when those queues are empty
are the other peers' queues trimmed, again the fullest first.  The fullest
queue is the one that drains slowest (its peer starved of CPU, stopped, or
unreachable), and the newest messages are the ones worth delivering.

Why dropping is safe.  Raft tolerates lost messages (§5.3: "the leader
retries").  A learner in the middle of a stream notices nothing; its leader
does: at each heartbeat it looks for a follower that made no progress while
AppendEntries were in flight, and after an election timeout's worth of such
heartbeats for a learner (a single one for a voter) it probes it again from
its last acknowledged index -- a bare AppendEntries, re-sent every heartbeat
while unanswered -- then streams the rest; a learner whose entries were
compacted away meanwhile is sent the snapshot (rafting/raft/replication.py
`_tick_leader`, `_send_append`).  A rejected AppendEntries (an earlier one
was dropped) backs the follower up the same way (`_on_append_response`).

Not counted: what already sits in a socket's write buffer, at most about
`batch_bytes` plus one message per peer (peer_link.py writes a batch only
once the previous one has drained).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Protocol


class Queue(Protocol):
    """What the budget needs of a peer's link (rafting/net/peer_link.py's
    PeerLink): named here, so that the budget imports no link."""

    peer_id: int
    queue: deque[bytes]
    queued_bytes: int

    def shed_oldest(self) -> None: ...


class SendBudget:
    """The bytes queued to all peers of one transport, and the bound on them.
    `links` is the transport's own (live) map of peer id to link."""

    __slots__ = ("limit", "queued", "shed_first", "links")

    def __init__(self, limit: int, links: Mapping[int, Queue]) -> None:
        self.limit = limit
        self.queued = 0  # payload bytes in every peer's queue (kept by PeerLink)
        self.shed_first: frozenset[int] = frozenset()
        self.links = links

    def shed(self) -> None:
        """Drop queued messages until the total is within the limit, by the
        policy of the module docstring."""
        if self.queued <= self.limit:
            return
        links = [link for link in self.links.values() if link.queue]
        first = [link for link in links if link.peer_id in self.shed_first]
        rest = [link for link in links if link.peer_id not in self.shed_first]
        for group in (first, rest):
            for link in sorted(group, key=lambda link: link.queued_bytes, reverse=True):
                while link.queue and self.queued > self.limit:
                    link.shed_oldest()
                if self.queued <= self.limit:
                    return
