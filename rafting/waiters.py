"""Clients waiting for their proposal to be applied: keyed by (index, term).

A leader that appends a proposal at index i in term t may lose leadership
before i commits; the next leader then writes its own entry at i, and that
is what gets applied there (§5.3: a follower's conflicting entries are
overwritten).  So "something was applied at i" does not mean "the proposal
was": by Log Matching (§5.3), the entry applied at i is the proposal if and
only if its term is t.  A waiter therefore resolves to success only on
(i, t); any other term at i means the proposal was superseded and will never
be applied -- the client should retry.  When a snapshot from the leader
jumps past i the entry is never seen here, and the outcome is unknown.
"""

from __future__ import annotations

import asyncio


class ProposalLost(Exception):
    """The proposal did not make it (or may not have): `outcome` is
    "superseded" (another entry was applied at its index: retry) or
    "unknown" (its index was covered by a snapshot before it was applied)."""

    def __init__(self, outcome: str, message: str, index: int, term: int) -> None:
        super().__init__(message)
        self.outcome = outcome
        self.index = index
        self.term = term


class Waiters:
    def __init__(self) -> None:
        self._waiting: dict[int, tuple[int, asyncio.Future]] = {}

    def __len__(self) -> int:
        return len(self._waiting)

    def expect(self, index: int, term: int) -> asyncio.Future:
        """A future that resolves to `term` once (index, term) is applied,
        or fails with ProposalLost."""
        future = asyncio.get_running_loop().create_future()
        old = self._waiting.get(index)
        if old is not None and not old[1].done():
            # Only possible after our own entry at `index` was replaced.
            old[1].set_exception(ProposalLost("superseded", _superseded(index, old[0], term), index, old[0]))
        self._waiting[index] = (term, future)
        return future

    def forget(self, index: int, future: asyncio.Future) -> None:
        current = self._waiting.get(index)
        if current is not None and current[1] is future:
            del self._waiting[index]

    def applied(self, index: int, term: int) -> None:
        """The entry (index, term) was applied here."""
        waiting = self._waiting.pop(index, None)
        if waiting is None:
            return
        expected, future = waiting
        if future.done():
            return
        if term == expected:
            future.set_result(term)
        else:
            future.set_exception(ProposalLost("superseded", _superseded(index, expected, term), index, expected))

    def skipped_through(self, index: int, term: int) -> None:
        """A snapshot through (index, term) replaced the state machine: the
        waiters at or below `index` will never see their entry applied."""
        for i in [i for i in self._waiting if i <= index]:
            expected, future = self._waiting.pop(i)
            if future.done():
                continue
            if i == index and term == expected:
                future.set_result(term)
            elif i == index:
                future.set_exception(ProposalLost("superseded", _superseded(i, expected, term), i, expected))
            else:
                future.set_exception(ProposalLost(
                    "unknown", f"index {i} was compacted into a snapshot from the leader before it was "
                    f"applied here; whether the proposal (term {expected}) committed is unknown", i, expected))


def _superseded(index: int, expected: int, found: int) -> str:
    return (f"superseded, retry: index {index} holds an entry of term {found}, "
            f"not this proposal's (term {expected}), which will never be applied")
