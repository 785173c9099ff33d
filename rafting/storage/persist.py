"""Step 1 of the core's Ready contract (rafting/raft/node.py), written once
for every store: the snapshot, the truncation, the entries and the hard
state, in that order, then one sync for the log (group commit).

The order matters only across a crash: a snapshot first, because it may
drop the log it covers (§7) and a truncation after it must not reach into
it (the core guarantees it does not); the hard state last, since saving it
is durable on return by itself.  The log is synced only if it changed.

One exception: a hard state that ends a lost-tail abstention (it lowers
`lost_tail_term`) is justified by the entries the node now holds
(rafting/raft/lost_tail.py), so the log is synced before it is saved.  The
other way round, a power cut between the two would leave a node that votes
freely without the entries it had acknowledged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from rafting.raft.messages import Entry, HardState, Snapshot
from rafting.raft.node import Ready


class _Writes(Protocol):
    @property
    def hard_state(self) -> HardState: ...
    def save_snapshot(self, snapshot: Snapshot) -> None: ...
    def truncate_from(self, index: int) -> None: ...
    def append(self, entries: Sequence[Entry]) -> None: ...
    def save_hard_state(self, hs: HardState) -> None: ...
    def sync(self) -> None: ...


def persist_ready(store: _Writes, ready: Ready) -> None:
    if ready.snapshot is not None:
        store.save_snapshot(ready.snapshot)
    if ready.truncate_from is not None:
        store.truncate_from(ready.truncate_from)
    if ready.entries:
        store.append(ready.entries)
    unsynced = bool(ready.entries) or ready.truncate_from is not None
    hs = ready.hard_state
    if hs is not None:
        if hs.lost_tail_term < store.hard_state.lost_tail_term:
            store.sync()  # the entries that end the abstention, before the word that it ended
            unsynced = False
        store.save_hard_state(hs)
    if unsynced and ready.sync:
        store.sync()  # none while the node is a learner: a later sync covers it all
