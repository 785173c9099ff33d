"""Step 1 of the core's Ready contract (rafting/raft/node.py), written once
for every store: the snapshot, the truncation, the entries and the hard
state, in that order, then one sync for the log (group commit).

The order matters only across a crash: a snapshot first, because it may
drop the log it covers (§7) and a truncation after it must not reach into
it (the core guarantees it does not); the hard state last, since saving it
is durable on return by itself.  The log is synced only if it changed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from rafting.raft.messages import Entry, HardState, Snapshot
from rafting.raft.node import Ready


class _Writes(Protocol):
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
    if ready.hard_state is not None:
        store.save_hard_state(ready.hard_state)
    if (ready.entries or ready.truncate_from is not None) and ready.sync:
        store.sync()  # none while the node is a learner: a later sync covers it all
