"""What a node saw that a person learning Raft wants to see (issue 20 item 5).

The core decides and says nothing: it has no clock and does no I/O, so it
cannot log.  Instead, on the few branches where Raft explains itself -- a
vote granted or refused and why, a Pre-Vote or election round begun and
ended, an AppendEntries refused by the consistency check, a conflicting
suffix discarded -- it appends a small frozen observation to the next
`Ready.observations`, and the caller decides what to make of it (the
agent writes rate-limited events.csv rows, rafting/agent/raft_rows.py).

None of these is on the path of a message that succeeds: a heartbeat or an
accepted AppendEntries creates nothing, so a swarm in steady state pays
nothing for them.  They come at elections and at a leader change, where
each is one object beside the message it explains.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Refusal(enum.Enum):
    """Why a vote (or pre-vote) was not granted."""

    STALE_LOG = "stale log"  # §5.4.1: the candidate's log is not at least as up to date as ours
    ALREADY_VOTED = "already voted"  # §5.2: one vote per term, first come first served
    ABSTAINING = "abstaining"  # lost_tail.py: this node lost synced entries and waits for a log through them
    LEASE = "leader lease"  # thesis §4.2.3: we hear from a live leader (Check-Quorum)
    STALE_TERM = "stale term"  # the request is of a term older than ours
    TERM_NOT_AHEAD = "term not ahead"  # §9.6: a pre-vote asks for a term past ours, or is refused


@dataclass(frozen=True, slots=True)
class VoteCast:
    """This node answered `candidate`'s RequestVote for `term` (or ignored
    it: a request inside a leader's lease is not answered at all, §4.2.3)."""

    candidate: int
    term: int  # the term asked for
    pre_vote: bool
    granted: bool
    reason: Refusal | None = None  # None when granted
    why: str = ""  # the particulars, in words ("voted for 2", "its last entry 10 of term 3, ours 12 of term 3")
    answered: bool = True


@dataclass(frozen=True, slots=True)
class RoundStarted:
    """This node began a Pre-Vote round or an election for `term`, asking `asked`."""

    term: int
    pre_vote: bool
    transfer: bool  # a leadership transfer's TimeoutNow started it (thesis §3.10)
    asked: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class RoundEnded:
    """A round this node began was decided by the votes in: `won` with a
    majority granting, or lost with more than a minority refusing."""

    term: int
    pre_vote: bool
    won: bool
    granted: tuple[int, ...]  # including its own
    refused: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class AppendRejected:
    """This node refused `leader`'s AppendEntries: Figure 2's consistency
    check failed at `prev_log_index` (our log ends before it, `ours` None,
    or holds term `ours` there instead of `prev_log_term`), or the message's
    `term` is older than ours (`stale_term`)."""

    leader: int
    term: int  # the message's term
    prev_log_index: int
    prev_log_term: int
    ours: int | None  # our entry's term at prev_log_index; None if we hold none there
    last_index: int  # where our log ends
    stale_term: bool = False


@dataclass(frozen=True, slots=True)
class LogTruncated:
    """§5.3: "If an existing entry conflicts with a new one (same index but
    different terms), delete the existing entry and all that follow it" --
    entries `first`..`last` went, `first` being of term `ours` here and of
    term `theirs` in `leader`'s log."""

    first: int
    last: int
    ours: int
    theirs: int
    leader: int


@dataclass(frozen=True, slots=True)
class SteppedDown:
    """This node stopped leading `term`, and `why` in words: Check-Quorum
    (thesis §6.2) heard from too few voters, or a message of a later term
    came (Figure 2: "convert to follower"), or its own removal committed."""

    term: int
    why: str


Observation = VoteCast | RoundStarted | RoundEnded | AppendRejected | LogTruncated | SteppedDown
