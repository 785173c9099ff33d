"""What `Swarm.apply` did with one committed entry."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Outcome:
    """What apply did with one command: kind is its tag ("invalid" if unreadable)."""

    kind: str
    applied: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.applied
