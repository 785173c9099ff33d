"""What the core hands its caller after a batch of input: one `Ready`.

A Ready is one instruction to the shell, taken in the order the driving
contract names (rafting/raft/node.py): send `early_messages`; persist
`hard_state`, `snapshot`, `truncate_from`, `entries` (one fsync); send
`messages`; restore from `snapshot` if `restore`, apply `committed`; then
`advance(ready)`.  `check_consistent` refuses to hand out a Ready whose
storage parts contradict each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rafting.raft.messages import AppendEntries, Entry, HardState, InstallSnapshot, Message, Snapshot, TimeoutNow
from rafting.raft.observations import Observation

# What a leader may send before it has persisted: none of these promises
# anything about its own disk.
EARLY = frozenset({AppendEntries, InstallSnapshot, TimeoutNow})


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
    # Votes, rounds, rejections and truncations, for the record (observations.py).
    observations: list[Observation] = field(default_factory=list)
    # False while this node is no voter (per the newest configuration in its
    # log, this Ready's entries included): the log is written but not fsynced.
    sync: bool = True

    def __bool__(self) -> bool:
        return bool(
            self.hard_state or self.snapshot or self.truncate_from is not None
            or self.entries or self.messages or self.committed or self.early_messages
            or self.lost_tails or self.observations
        )


def check_consistent(rd: Ready) -> None:
    """A Ready is one instruction to storage: its parts must fit together in
    the order snapshot, truncate, append (issue 9: a truncation inside the
    snapshot it also handed out wedged a node).  A contradiction is a bug in
    the core; refuse to hand it out."""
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
