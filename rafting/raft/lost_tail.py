"""A log that lost its tail: the leader believes it, the node abstains.

A follower's log can lose entries it acknowledged (storage repaired a
damaged tail, or a power cut took writes with fsync off).  The leader then
sees rejections below the match index it holds for it, believes them, and
re-replicates from the follower's real end, reporting it in
`Ready.lost_tails` (`_believe_lost_tail`).  A node whose storage lost
*synced* records abstains from elections until it has caught up with a
later leader (`_abstaining`, which says why that is safe, and
`_end_abstention_if_caught_up`).
"""

from __future__ import annotations

from rafting.raft.messages import AppendEntriesResponse
from rafting.raft.progress import Progress
from rafting.raft.state import NodeState


class LostTail(NodeState):
    def _abstaining(self) -> bool:
        """Lost-tail abstention, a simpler rule than Protocol-Aware Recovery's
        (Alagappan et al., FAST 2018): a node whose storage repaired damage
        to records it had synced -- so it may have acknowledged entries it no
        longer holds -- records its term R at that moment (`lost_tail_term`,
        persisted before the repair) and, until it has matched a leader of a
        term T > R up to an entry of term T, grants no vote or pre-vote and
        never campaigns.

        Why it is safe: an entry e it acknowledged and that was committed
        counting its acknowledgement was committed in some term C <= R (it
        acknowledged in its own term, which never exceeds R).  By Leader
        Completeness (§5.4.3) every leader of a term T > R >= C holds e, and
        e's term is at most C < T, so in that leader's log e precedes every
        entry of term T.  Matching the leader's log up to a term-T entry
        therefore gives this node e back; before that, its vote could elect
        a candidate lacking e (a majority for e may have needed it).  A
        leader of R itself is not enough: it may hold e beyond what it has
        sent.  The price: while a node abstains, the others must form a
        quorum without it -- at most a minority may abstain at once.  A torn
        write of records never synced sets nothing (nobody saw them)."""
        return self.lost_tail_term > 0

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
        """The follower's side: it now shares the leader's log up to
        `last_new`."""
        if self.lost_tail_term and self.term > self.lost_tail_term and self.log.term_at(last_new) == self.term:
            # Matched a leader of a later term up to one of its own entries:
            # we hold every entry we may have helped commit (see _abstaining).
            self.lost_tail_term = 0
            self._hs_dirty = True
