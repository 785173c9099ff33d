"""The leader's judgement of its followers' silence: the paper's Table III
`failure` (a node found unresponsive) and `recovery` rows.

A `failure` row must mean a failure, at any size of swarm and on a loaded
machine, where a hundred processes share two cores and a learner runs at
the lowest priority.  So a peer is named failed only on evidence:

- gone.  The peer's process is gone, as this node's transport tells it
  (`gone(peer)`: Transport.closed_by_peer -- the connection to it was
  closed by its end, as a SIGKILL or a crash closes every socket at once,
  and none is open again).  It is named once it has also been silent for
  its bound: a voter for an election timeout (the shortest); a learner -- sent a
  heartbeat only once an election timeout when it has nothing else coming
  (rafting/raft/replication.py) -- for LEARNER_SILENCE_S, or both election
  bounds together if that is longer.  A killed agent is caught so, as fast
  as before.
- silent with its connection open: stopped (SIGSTOP), cut off by a
  partition, or only starved -- a learner at nice 19 on a loaded machine
  answers seconds late without anything having failed.  A peer heard from
  and then silent is named after HANG_SILENCE_S, or after HANG_FACTOR times
  the longest silence after which any peer was heard again during this
  node's watches, if that is longer: a bound that grows with what the
  machine has shown live peers to do.
- never heard.  A peer this node has never heard from is, at start-up, most
  often one still connecting: a hundred processes dial each other at once,
  and a learner may need seconds to open the connection its answers travel
  on (rafting/net/transport.py: every node answers on a connection of its
  own).  It is named once the watch has lasted longer than FIRST_CONTACT_S,
  and than FIRST_CONTACT_FACTOR times the longest any peer took to be first
  heard in this leadership -- a bound that grows with the start-up it
  watches -- unless it is gone first (above).

Silence counts from the later of the peer's last message and the start of
the watch, which starts when this node becomes leader (as a follower it
hears only the leader, so the others' silence means nothing until then)
and again when this node was itself stopped or starved (`our_lateness`):
its silence is not theirs.  Only a message ends a failure: a `recovery` row
means the peer was heard again.  Told that the run ends (`ending`: the
supervisor stops every follower before the leader), the node names no more
failures.

Pure bookkeeping: time comes in as `now` (time.monotonic()), the rows go out
as `Verdict`s for telemetry.py to write.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from collections.abc import Set as AbstractSet
from typing import NamedTuple

LEARNER_SILENCE_S = 1.0  # a learner gone and silent this long (at least) is a `failure`
HANG_SILENCE_S = 5.0  # a peer silent this long with its connection open is a `failure`, at least
HANG_FACTOR = 2.0  # ... or this many times the longest silence a live peer has come back from
FIRST_CONTACT_S = 10.0  # a peer never heard is given this long from the watch's start, at least
FIRST_CONTACT_FACTOR = 2.0  # ... and this many times the slowest first contact of the watch


class Verdict(NamedTuple):
    kind: str  # "failure" or "recovery"
    peer: int
    detail: str


class SilenceWatch:
    """One node's view of its peers' silence (module docstring)."""

    def __init__(self, election_min_s: float, election_max_s: float) -> None:
        self.voter_limit = election_min_s
        # An idle learner hears from the leader about once an election timeout
        # (the longest), so it is given that and one more, LEARNER_SILENCE_S at least.
        self.learner_limit = max(LEARNER_SILENCE_S, election_min_s + election_max_s)
        self._hang_floor = max(HANG_SILENCE_S, self.learner_limit)
        self._longest_gap = 0.0  # the longest silence, within a watch, that a peer was heard after
        self.silent: set[int] = set()
        self._silent_at: dict[int, float] = {}  # when each silent peer was named failed
        self._last_heard: dict[int, float] = {}  # real messages only
        self._watching = False  # this node leads (and the run is not ending)
        self._ending = False
        self._lead_began = 0.0
        self._watch_from = 0.0  # the lead's start, or this node's own lateness since
        self._answered: set[int] = set()  # peers heard since the lead began
        self._slowest_first = 0.0  # s from the lead's start to the latest first contact

    def heard(self, peer: int, now: float) -> None:
        before = self._last_heard.get(peer)
        self._last_heard[peer] = now
        if not self._watching:
            return
        if peer not in self._answered:
            self._answered.add(peer)
            self._slowest_first = max(self._slowest_first, now - self._lead_began)
        elif before is not None and before >= self._watch_from and peer not in self.silent:
            # A live peer came back from this silence (one named failed was not live).
            self._longest_gap = max(self._longest_gap, now - before)

    @property
    def hang_limit(self) -> float:
        return max(self._hang_floor, HANG_FACTOR * self._longest_gap)

    def lead_began(self, now: float) -> None:
        """This node just became leader: a new watch, nobody silent yet."""
        self._watching = not self._ending
        self.silent.clear()
        self._silent_at.clear()
        self._lead_began = self._watch_from = now
        self._answered = set()
        self._slowest_first = 0.0

    def lead_ended(self) -> None:
        self._watching = False

    def our_lateness(self, now: float) -> None:
        """We were stopped (SIGSTOP) or starved: nobody's silence counts from before now."""
        self._watch_from = now

    def ending(self) -> None:
        """The run ends: the followers are being stopped, not failing."""
        self._ending = True
        self._watching = False

    def never_heard_limit(self) -> float:
        return max(FIRST_CONTACT_S, FIRST_CONTACT_FACTOR * self._slowest_first)

    def judge(self, now: float, peers: Iterable[int], learners: AbstractSet[int],
              gone: Callable[[int], bool]) -> list[Verdict]:
        """The rows due now for `peers` (the members but this node); `gone(peer)`:
        the transport's word that its process is gone (module docstring)."""
        if not self._watching:
            return []
        out = []
        last_heard, silent, since = self._last_heard, self.silent, self._watch_from
        shortest = self.voter_limit  # no bound is shorter (_bound): a peer heard since is not looked at further
        for peer in peers:
            heard = last_heard.get(peer)
            if peer in silent:
                if heard is not None and heard >= self._silent_at[peer]:
                    silent.discard(peer)
                    del self._silent_at[peer]
                    out.append(Verdict("recovery", peer, "heard from again"))
                continue
            silence = now - max(heard or 0.0, since)
            if silence <= shortest:
                continue  # the leader judges every tick: at 200 agents this loop was 8% of its time
            limit, detail = self._bound(heard, peer in learners, gone(peer))
            if silence > limit:
                self.silent.add(peer)
                self._silent_at[peer] = now
                out.append(Verdict("failure", peer, detail if peer not in learners else f"{detail} (a learner)"))
        return out

    def _bound(self, heard: float | None, learner: bool, gone: bool) -> tuple[float, str]:
        """How long a peer may be silent, and the words of its row (module docstring)."""
        if gone:
            if learner:
                return self.learner_limit, f"silent for {self.learner_limit:g} s, its connection lost"
            return self.voter_limit, "silent for an election timeout, its connection lost"
        if heard is not None:
            return self.hang_limit, f"silent for {self.hang_limit:.3g} s, its connection open"
        return self.never_heard_limit(), f"never heard from in {self.never_heard_limit():g} s"
