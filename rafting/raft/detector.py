"""How long a follower waits for its leader: a failure detector that adapts.

§5.2's fixed election timeout assumes a steady round trip.  A link that
delays each message by a varying amount makes heartbeats arrive late, and a
follower with a short fixed timeout calls needless elections; one with a
long timeout is slow to notice a leader that really stopped.  The φ accrual
detector (Hayashibara, Défago, Yared, Katayama, SRDS 2004; Cassandra's and
Akka's) judges the current silence against the gaps between the arrivals
seen so far: with the gaps modelled as normal with mean μ and deviation σ,
φ(t) = -log10 P(gap > t), and the leader is suspected once φ passes a
threshold Φ.  φ grows with t, so φ(t) > Φ exactly when t > μ + z·σ with
z = Q⁻¹(10^-Φ) (Φ = 8, Cassandra's default, gives z ≈ 5.6): the detector
keeps the mean and variance of the last `window` gaps and reports that
patience.

Time is the core's tick.  An arrival is a tick in which anything came from
the leader (an AppendEntries, a heartbeat, a snapshot chunk): several
messages in one tick are one arrival, so a burst of appends does not
shrink the mean to nothing.  A gap counted in whole ticks is off by up to a
tick at either end, so σ is never taken below that rounding's own spread
(a variance of 1/6 tick²): a perfectly regular heartbeat does not make a
detector that fires one tick late.

The detector knows nothing of the floor, the ceiling or the random spread
the election timeout adds (state.py `_adapt_timeout`); it only measures.
A new leader (or a new term) starts a new history: the gaps of a leader
are no evidence about the next one's.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import NormalDist

MIN_GAPS = 4
"""Gaps needed before the detector has an opinion; until then the fixed
randomized timeout of §5.2 applies."""

ROUNDING_VARIANCE = 1 / 6
"""The variance of the difference of two independent roundings to a whole
tick (each uniform over one tick: 1/12 apiece)."""


def phi_to_sigmas(phi: float) -> float:
    """z such that a normal gap exceeds μ + z·σ with probability 10^-phi."""
    return NormalDist().inv_cdf(1 - 10.0 ** -phi)


class SilenceDetector:
    """The arrival history of one leader's messages, in ticks."""

    def __init__(self, window: int, phi: float) -> None:
        self._gaps: deque[int] = deque()
        self._window = window
        self._sigmas = phi_to_sigmas(phi)
        self._sum = 0  # of the gaps held (integers: no drift)
        self._squares = 0
        self._source: tuple[int, int] | None = None  # (term, leader) the history is of
        self._last: int | None = None  # tick of the latest arrival

    def heard(self, term: int, leader: int, now: int) -> None:
        """Something from `leader` of `term` arrived at tick `now`."""
        if self._source != (term, leader):
            self.forget()
            self._source = (term, leader)
        last, self._last = self._last, now
        if last is None or now <= last:
            return  # the first arrival, or one more in the same tick
        gap = now - last
        self._gaps.append(gap)
        self._sum += gap
        self._squares += gap * gap
        if len(self._gaps) > self._window:
            old = self._gaps.popleft()
            self._sum -= old
            self._squares -= old * old

    def forget(self) -> None:
        self._gaps.clear()
        self._sum = self._squares = 0
        self._source = self._last = None

    @property
    def samples(self) -> int:
        return len(self._gaps)

    def mean(self) -> float:
        return self._sum / len(self._gaps) if self._gaps else 0.0

    def variance(self) -> float:
        n = len(self._gaps)
        if n < 2:
            return 0.0
        return max(0.0, (self._squares - self._sum * self._sum / n) / (n - 1))

    def patience(self) -> int | None:
        """Whole ticks of silence after which the leader is suspected
        (φ past the threshold), or None while the history is too short."""
        if len(self._gaps) < MIN_GAPS:
            return None
        sigma = math.sqrt(max(self.variance(), ROUNDING_VARIANCE))
        return math.ceil(self.mean() + self._sigmas * sigma)
