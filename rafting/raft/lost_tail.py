"""A log that lost its tail: the leader believes it, the node abstains.

A follower's log can lose entries it acknowledged (storage repaired a
damaged tail of synced records).  The leader then sees rejections below the
match index it holds for it, believes them, and re-replicates from the
follower's real end, reporting it in `Ready.lost_tails`
(`_believe_lost_tail`).  The node itself abstains from elections until it
provably holds again every entry it may have acknowledged (`_abstaining`,
`_vote_allowed` and `_end_abstention_if_caught_up`, whose docstrings give
the rule and the proof); an operator may end it by hand
(`forget_lost_tail`), at the risk named there.

What the node knows of its loss is kept in its hard state, written before
storage cut anything: the term R it was in (`lost_tail_term`), and the index
S and term of the last entry it had synced (`lost_tail_index`,
`lost_tail_last_term`; 0 when storage could not tell, and then only a leader
of a later term ends the abstention).
"""

from __future__ import annotations

from dataclasses import replace

from rafting.raft.messages import AppendEntriesResponse, HardState, RequestVote
from rafting.raft.progress import Progress
from rafting.raft.state import NodeState


class LostTail(NodeState):
    def _abstaining(self) -> bool:
        """A node whose storage lost synced records may have acknowledged
        an entry e it no longer holds, and e may have been committed counting
        that acknowledgement -- even later, if the acknowledgement is still
        in flight.  Two things follow.

        It never campaigns: a majority holding e may need it, so without e
        it could win and then overwrite e.

        It votes only for a candidate whose log is at least as up to date as
        the log it lost, (lost_tail_last_term, lost_tail_index), as well as
        its own (`_vote_allowed`).  Leader Completeness (§5.4.3) argues from
        a voter that holds e when it votes; the lost log held e (it
        acknowledged only what it had synced, so e's index is at most S), and
        §5.4.1's check against that log gives the candidate e by the paper's
        own argument.  So abstainers do not block an election that a
        candidate holding what they lost can win; if a majority truly lost
        records that nobody else holds, nobody can win, which is right: those
        may be committed entries that exist nowhere any more.  A node that
        cannot tell how far its log reached (S = 0) grants no vote at all.

        A torn write of records never synced sets nothing (nobody saw them)."""
        return self.lost_tail_term > 0

    def _vote_allowed(self, msg: RequestVote) -> bool:
        """May this node grant `msg` (a vote or a pre-vote) as far as a lost
        tail goes?  See `_abstaining`."""
        if not self._abstaining():
            return True
        if self.lost_tail_index == 0:
            return False
        if msg.last_log_term != self.lost_tail_last_term:
            return msg.last_log_term > self.lost_tail_last_term
        return msg.last_log_index >= self.lost_tail_index

    def _believe_lost_tail(self, sender: int, pr: Progress, msg: AppendEntriesResponse) -> bool:
        """The leader's side: a rejection from `sender` says its log ends
        below the match we hold for it.  True if so (and handled)."""
        if msg.conflict_term == 0 and msg.conflict_index - 1 < pr.match <= msg.match_index:
            # Its log ends below what it acknowledged, answering a message
            # sent at or above that: it lost its tail (storage repaired a
            # damaged record, or a power cut took unsynced writes).  Believe
            # its real last index, which we matched before, and re-replicate
            # from there -- else the rule below would ignore it for ever.
            last = msg.conflict_index - 1
            self._out_lost_tails.append((sender, pr.match, last))
            pr.match = last
            pr.commit_sent = min(pr.commit_sent, last)
            pr.probe(last + 1)
            self._send_append(sender)
            return True
        return False

    def _end_abstention_if_caught_up(self, last_new: int) -> None:
        """The follower's side: its log now matches the leader of its
        current term T up to `last_new`.  The abstention ends if

        (a) last_new >= S: every entry e it may have acknowledged lies at or
            below S, was acknowledged in a term C <= R <= T, and if committed
            at all was committed in C, counting acknowledgements sent in C.
            A leader of term T > C holds e (Leader Completeness, §5.4.3); the
            leader of C holds every entry it replicated in C.  Either way the
            leader's log holds e at its index, and ours now matches it there.
            This holds even if our acknowledgement of e is still on its way
            to the leader of C and e is committed only later: e is in that
            leader's log already.  (Ending at the leader's commit index
            instead would not: e may lie beyond it, committed later counting
            the acknowledgement in flight -- the simulator keeps a canary of
            that rule, rafting/sim/canaries.py.)  Or if

        (b) T > R and the entry at last_new is of term T: e, committed in a
            term C <= R < T, precedes in the leader's log every entry of
            term T, so it lies below last_new.  This is the rule for a node
            that cannot tell S.

        The entries that justify the end are made durable before the hard
        state that records it (rafting/storage/persist.py)."""
        if not self.lost_tail_term:
            return
        through_lost_log = self.lost_tail_index and last_new >= self.lost_tail_index
        later_leader = self.term > self.lost_tail_term and self.log.term_at(last_new) == self.term
        if through_lost_log or later_leader:
            self._clear_lost_tail()

    def forget_lost_tail(self) -> bool:
        """The operator's way out when a majority truly lost synced records
        and no candidate can win (compare etcd's --force-new-cluster): this
        node votes and campaigns again as if it had lost nothing.  The risk,
        which the caller must name: an entry it acknowledged may have been
        committed and exist nowhere else, and it can now help elect a leader
        without it -- a committed entry lost for good.  True if it was
        abstaining."""
        if not self._abstaining():
            return False
        self._clear_lost_tail()
        return True

    def _clear_lost_tail(self) -> None:
        self.lost_tail_term = self.lost_tail_index = self.lost_tail_last_term = 0
        self._hs_dirty = True


def record_lost_tail(hs: HardState, index: int, last_term: int) -> HardState:
    """The hard state of a node whose storage is about to cut off synced
    records: it abstains from its current term on, waiting for a log through
    `index` (the last entry synced, of term `last_term`; 0, 0 if unknown).
    A node already abstaining waits for the later of both losses, and for
    nothing it cannot tell.  A node that never had a term never answered
    anyone, so it lost nothing it acknowledged."""
    if not hs.term:
        return hs
    if hs.lost_tail_term:
        known = index and hs.lost_tail_index
        index = max(index, hs.lost_tail_index) if known else 0
        last_term = max(last_term, hs.lost_tail_last_term) if known else 0
    return replace(hs, lost_tail_term=hs.term, lost_tail_index=index, lost_tail_last_term=last_term)
