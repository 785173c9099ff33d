"""Chaos on the transport: a partition drops traffic, closes nothing.

`block(peers)` silently drops all traffic to and from those peers while
keeping the connections open, as a network partition does (a partition
closes nothing, so it does not call `on_peer_down`); `heal()` ends it.
`set_blocked(peers)` makes the blocked set exactly `peers`: a new partition
replaces the one before it (cluster/supervisor/reach.py).

The set is changed in place, never rebound: every receiving path holds it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

if TYPE_CHECKING:
    from rafting.net.peer_link import PeerLink


class Partition:
    """The blocking half of the Transport (a mixin: it owns `_blocked` and
    reads the transport's `_links`)."""

    _blocked: set[int]
    _links: dict[int, PeerLink]

    def block(self, peer_ids: Iterable[int]) -> None:
        """Drop all traffic to and from `peer_ids` until healed."""
        for pid in peer_ids:
            self._blocked.add(pid)
            link = self._links.get(pid)
            if link is not None:
                link.discard_queue()  # what was "in flight" is lost in the partition

    def set_blocked(self, peer_ids: Iterable[int]) -> None:
        """Drop all traffic to and from exactly `peer_ids`: those blocked
        before and not named are heard again."""
        wanted = set(peer_ids)
        self.block(wanted - self._blocked)
        self._blocked.intersection_update(wanted)

    def heal(self, peer_ids: Iterable[int] | None = None) -> None:
        """End the block of `peer_ids`, or of every peer."""
        self._blocked.difference_update(set(self._blocked) if peer_ids is None else peer_ids)

    @property
    def blocked(self) -> frozenset[int]:
        return frozenset(self._blocked)
