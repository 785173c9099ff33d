"""What the core refuses, and why: the exceptions its public calls raise."""

from __future__ import annotations


class NotLeader(Exception):
    """Only the leader takes proposals; `leader_hint` is whom to ask."""

    def __init__(self, leader_hint: int | None, reason: str = "not the leader") -> None:
        super().__init__(f"{reason} (leader: {leader_hint})")
        self.leader_hint = leader_hint


class EntryTooLarge(ValueError):
    """A proposal larger than `RaftSettings.max_entry_bytes`."""


class ConfigChangeRefused(Exception):
    """A membership change that cannot be made now, and why."""
