"""The Raft core's settings, in ticks: the core has no clock.

A run's settings give the tick counts in milliseconds (the `[raft]` table of
rafting/settings.py, which turns them into ticks of `tick_ms` in one place);
the defaults give a 50 ms heartbeat and a 150-300 ms randomized election
timeout at 10 ms a tick, the figures of the design.  With the adaptive
timeout (detector.py) election_ticks_min is the floor of a follower's
timeout (and the lease within which it ignores vote requests) and
election_ticks_max its ceiling (and the silence of a quorum after which a
leader steps down).
"""

from __future__ import annotations

from dataclasses import dataclass

from rafting.raft.detector import MIN_GAPS


@dataclass(frozen=True)
class RaftSettings:
    heartbeat_ticks: int = 5
    """A leader sends AppendEntries to every follower this often."""
    election_ticks_min: int = 15
    """Lower end of the randomized election timeout (§5.2) -- the floor of
    the adaptive one; also the lease within which a live leader's followers
    ignore vote requests (and, fixed, the Check-Quorum period)."""
    election_ticks_max: int = 30
    """Upper end (exclusive) of the randomized election timeout -- the
    ceiling of the adaptive one, and then the silence of a quorum after
    which a leader steps down (Check-Quorum)."""
    max_entries_per_message: int = 512
    """Batching: at most this many entries in one AppendEntries."""
    max_bytes_per_message: int = 1 << 20
    """Batching: at most about this many bytes of entry data in one
    AppendEntries (one entry is always allowed)."""
    max_entry_bytes: int = 1 << 20
    """The largest command `propose` takes, in bytes of data; larger ones are
    refused with `EntryTooLarge`.  With `max_bytes_per_message` and
    `max_entries_per_message` it bounds an AppendEntries on the wire
    (`rafting.raft_wire.max_append_entries_size`), which must fit the network's frame."""
    max_inflight: int = 8
    """AppendEntries in flight to one follower before the leader waits."""
    snapshot_chunk_bytes: int = 64 << 10
    """InstallSnapshot sends a snapshot in chunks of this size, one chunk a
    round trip, so a large snapshot never holds up heartbeats."""
    snapshot_entries: int = 2000
    """Suggest a snapshot once this many entries were applied since the last."""
    snapshot_log_bytes: int = 512 << 10
    """... or once the log holds this many bytes of entry data.  Every node
    holds its log in memory: at 200 agents an entry is 3.2 KB, so 2000 of
    them were 6.4 MiB on every node; 512 KiB is a snapshot every ~16 s there
    (the swarm's state is a few KB), and at 5 agents `snapshot_entries`
    still comes first."""
    pre_vote: bool = True
    """Thesis §9.6: ask for votes without changing term first."""
    check_quorum: bool = True
    """A leader that has not heard from a majority within the election
    timeout steps down; followers in touch with a leader ignore votes."""
    adaptive_timeout: bool = True
    """Followers judge the leader's silence against the arrival history of
    its messages (a phi accrual failure detector, rafting/raft/detector.py):
    the election timeout is then the detector's patience, at least
    election_ticks_min and below election_ticks_max, plus a random spread of
    election_spread_ticks.  Off: the fixed [election_ticks_min,
    election_ticks_max) of the paper."""
    election_spread_ticks: int = 4
    """With adaptive_timeout: the random spread added to the detector's
    timeout, so that the followers of a stopped leader do not all campaign
    at once (at most election_ticks_max - election_ticks_min of it)."""
    detector_phi: float = 8.0
    """With adaptive_timeout: suspect the leader once phi (-log10 of the
    chance that its next message is still to come) passes this (Cassandra's
    default, 8: about mean + 5.6 deviations of the gaps between arrivals)."""
    detector_window: int = 100
    """With adaptive_timeout: how many of the latest gaps between the
    leader's arrivals the detector keeps."""

    def __post_init__(self) -> None:
        if not 0 < self.heartbeat_ticks < self.election_ticks_min < self.election_ticks_max:
            raise ValueError(
                "need 0 < heartbeat_ticks < election_ticks_min < election_ticks_max, got "
                f"{self.heartbeat_ticks}, {self.election_ticks_min}, {self.election_ticks_max}"
            )
        if self.adaptive_timeout:
            if self.election_spread_ticks < 1:
                raise ValueError(f"need election_spread_ticks >= 1, got {self.election_spread_ticks}")
            if not 0 < self.detector_phi <= 12 or self.detector_window < MIN_GAPS:
                raise ValueError(f"need 0 < detector_phi <= 12 and detector_window >= {MIN_GAPS}, got "
                                 f"{self.detector_phi}, {self.detector_window}")
        if (self.max_entries_per_message < 1 or self.max_inflight < 1 or self.snapshot_chunk_bytes < 1
                or self.max_entry_bytes < 1):
            raise ValueError("max_entries_per_message, max_inflight, snapshot_chunk_bytes and max_entry_bytes "
                             "must be >= 1")

    @property
    def spread_ticks(self) -> int:
        """The adaptive timeout's random spread, as far as the window
        between floor and ceiling allows."""
        return min(self.election_spread_ticks, self.election_ticks_max - self.election_ticks_min)

    @property
    def max_message_data(self) -> int:
        """The most entry data one AppendEntries carries: a batch stops before
        passing `max_bytes_per_message`, except that one entry (at most
        `max_entry_bytes`) always goes."""
        return max(self.max_bytes_per_message, self.max_entry_bytes)
