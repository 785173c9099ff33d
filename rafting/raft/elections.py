"""Elections: terms, votes, Pre-Vote and Check-Quorum (§5.2, §5.4.1; thesis §9.6).

A follower that hears from no leader for a randomized election timeout
first asks, in a Pre-Vote round, whether it could win (for term + 1, which
nobody takes yet), so a node that rejoins after a partition does not bump
everyone's term; only then does it campaign for real.  A vote is granted
once per term, to a candidate whose log is at least as up to date (§5.4.1).
Check-Quorum: a leader that heard from no majority during a whole election
timeout steps down at its end (at most two timeouts after the cut), and
followers that hear from a live leader ignore vote requests (its lease).

With the adaptive timeout (detector.py, `adaptive_timeout`) a follower's
timeout is its detector's patience for this leader, between the floor
election_ticks_min and the ceiling election_ticks_max, plus a random
spread; the lease stays the floor, so a follower never refuses a vote
for longer than the soonest any detector may fire, and the leader steps
down once a majority has been silent for the ceiling, the longest any
detector waits: it never leaves while its followers still trust it.
A node that crashes with its sockets open is noticed earlier by the
transport: `leader_unreachable` campaigns after a short random delay.

Who may campaign: a voter, unless it abstains after losing its log's tail
(lost_tail.py: it then votes only for a log at least as up to date as the
one it lost); and a node whose own removal is appended but not committed.
"""

from __future__ import annotations

from rafting.raft.messages import (
    AppendEntries,
    AppendEntriesResponse,
    EntryKind,
    InstallSnapshot,
    Message,
    RequestVote,
    RequestVoteResponse,
    TimeoutNow,
)
from rafting.raft.observations import AppendRejected, Refusal, RoundEnded, RoundStarted, SteppedDown, VoteCast
from rafting.raft.progress import Progress
from rafting.raft.state import NodeState, Role


class Elections(NodeState):
    def leader_unreachable(self) -> bool:
        """The transport saw the leader's connection drop (its process died):
        forget the leader -- so this node no longer refuses votes for it --
        and campaign after a short random delay instead of a whole election
        timeout.  The delay, up to two heartbeats, keeps the followers that
        all noticed at once from splitting the vote.  True if this node will
        campaign early (a learner or an abstainer never campaigns)."""
        if self.role is not Role.FOLLOWER or self.leader_id is None:
            return False
        self.leader_id = None
        if not self._may_campaign():
            return False
        delay = self.rng.randrange(1, 2 * self.settings.heartbeat_ticks + 1)
        self.election_elapsed = max(0, self._timeout - delay)
        return True

    def _in_lease(self) -> bool:
        return (
            self.settings.check_quorum
            and self.leader_id is not None
            and self.election_elapsed < self.settings.election_ticks_min
        )

    def _may_campaign(self) -> bool:
        """A voter campaigns; so does a node whose own removal is appended
        but not committed -- otherwise a leader that dies right after
        replicating "remove X" only to X could leave nobody electable (the
        others need X's vote, and X's longer log refuses theirs).  Votes are
        still counted in the latest configuration.  A node that knows its
        removal is committed never campaigns (thesis §4.2.3)."""
        if self._abstaining():
            return False
        if self.is_voter:
            return True
        log = self.log
        return log.config_index > self.commit_index and self.id in log.config_at(log.config_index - 1).voters

    def _accept_higher_term(self, sender: int, message: Message) -> bool:
        """Figure 2, all servers: "If RPC request or response contains term T
        > currentTerm: set currentTerm = T, convert to follower" -- except
        for pre-votes, which change no one's term, and for vote requests
        that arrive while we hear from a live leader (thesis §4.2.3)."""
        if isinstance(message, RequestVote):
            if self._in_lease() and not message.transfer:
                self._observe(VoteCast(sender, message.term, message.pre_vote, False, Refusal.LEASE,
                                       f"heard from leader {self.leader_id} within the minimum election timeout",
                                       answered=False))
                return False
            if message.pre_vote:
                return True
        if isinstance(message, RequestVoteResponse) and message.pre_vote and message.vote_granted:
            return True
        leader = sender if isinstance(message, (AppendEntries, InstallSnapshot, TimeoutNow)) else None
        if self.role is Role.LEADER:
            self._observe(SteppedDown(self.term, f"node {sender} is in a later term, {message.term}"))
        self._become_follower(message.term, leader)
        return True

    def _answer_stale(self, sender: int, message: Message) -> None:
        """A message from an older term: tell the sender our term so it steps
        down; responses from older terms are dropped."""
        if isinstance(message, (AppendEntries, InstallSnapshot)):
            at = (message.prev_log_index, message.prev_log_term) if isinstance(message, AppendEntries) else (0, 0)
            self._observe(AppendRejected(sender, message.term, *at, None, self.log.last_index, stale_term=True))
            self._send(sender, AppendEntriesResponse(self.term, False))
        elif isinstance(message, RequestVote):
            self._observe(VoteCast(sender, message.term, message.pre_vote, False, Refusal.STALE_TERM,
                                   f"its term {message.term} is older than ours {self.term}"))
            self._send(sender, RequestVoteResponse(self.term, False, message.pre_vote))

    def _campaign(self, pre_vote: bool, transfer: bool = False) -> None:
        """§5.2: "increment currentTerm, vote for self, reset election timer,
        send RequestVote RPCs to all other servers" -- after a Pre-Vote round
        that asks for term + 1 without taking it."""
        self.election_elapsed = 0
        self._reset_timeout()
        self.leader_id = None
        if pre_vote:
            self.role = Role.PRE_CANDIDATE
            term = self.term + 1
        else:
            self.role = Role.CANDIDATE
            self._set_term(self.term + 1)
            self.voted_for = self.id
            self._hs_dirty = True
            term = self.term
        self._votes = {self.id: True}
        asked = tuple(sorted(self.config.voters - {self.id}))
        self._observe(RoundStarted(term, pre_vote, transfer, asked))
        if self._tally() is True:
            self._end_round(True)
            return
        for peer in asked:
            self._send(peer, RequestVote(term, self.id, self.log.last_index, self.log.last_term, pre_vote, transfer))

    def _tally(self) -> bool | None:
        voters = self.config.voters
        granted = sum(1 for v, ok in self._votes.items() if ok and v in voters)
        refused = sum(1 for v, ok in self._votes.items() if not ok and v in voters)
        if granted >= self.config.quorum():
            return True
        if refused > len(voters) - self.config.quorum():
            return False
        return None

    def _end_round(self, won: bool) -> None:
        """The votes in decide this round: won, on to the election (after a
        pre-vote) or to leading; lost, back to follower in our own term."""
        pre_vote = self.role is Role.PRE_CANDIDATE
        voters = self.config.voters
        self._observe(RoundEnded(self.term + 1 if pre_vote else self.term, pre_vote, won,
                                 tuple(sorted(v for v, ok in self._votes.items() if ok and v in voters)),
                                 tuple(sorted(v for v, ok in self._votes.items() if not ok and v in voters))))
        if not won:
            self._become_follower(self.term, None)
        elif pre_vote:
            self._campaign(pre_vote=False)
        else:
            self._become_leader()

    def _become_leader(self) -> None:
        self.role = Role.LEADER
        self.leader_id = self.id
        self.heartbeat_elapsed = 0
        self.election_elapsed = 0
        self.transfer_target = None
        self.progress = {
            peer: Progress(next=self.log.last_index + 1, heard_at=self.now) for peer in self.config.members - {self.id}
        }
        # §5.4.2 / §8: a no-op of the new term lets earlier entries commit.
        self._append(EntryKind.NOOP, b"")

    def _quorum_active(self) -> bool:
        """Check-Quorum (thesis §6.2) with the fixed timeout: did a majority
        of the voters answer within this election timeout (the period of
        election_ticks_min that just ended)?  Starts the next period."""
        voters = self.config.voters
        active = sum(1 for p, pr in self.progress.items() if p in voters and pr.recent_active)
        active += self.id in voters
        for pr in self.progress.values():
            pr.recent_active = False
        if active >= self.config.quorum():
            return True
        self._observe(SteppedDown(self.term, f"Check-Quorum: heard from {active} of {len(voters)} voters "
                                  "(ourselves included) within an election timeout"))
        return False

    def _quorum_heard(self) -> bool:
        """The adaptive timeout's Check-Quorum, judged every tick: has a
        majority of the voters answered within election_ticks_max -- the
        ceiling of every follower's timeout?  A majority silent that long
        has, each of them, stopped believing in this leader (or cannot
        tell it so), so it steps down; a leader whose followers' detectors
        are still patient never does.  Cut off, it steps down at most
        election_ticks_max ticks after the last answer.  A voter new to the
        leader counts as heard from the moment the leader first asks."""
        voters, now = self.config.voters, self.now
        heard = int(self.id in voters)
        for peer in voters:
            pr = self.progress.get(peer)
            if pr is None:
                continue
            if pr.heard_at is None:
                pr.heard_at = now
            heard += now - pr.heard_at < self.settings.election_ticks_max
        if heard >= self.config.quorum():
            return True
        self._observe(SteppedDown(self.term, f"Check-Quorum: heard from {heard} of {len(voters)} voters "
                                  "(ourselves included) within the longest election timeout"))
        return False

    def _on_request_vote(self, sender: int, msg: RequestVote) -> None:
        """Figure 2 RequestVote receiver: grant if we have not voted for
        another in this term and the candidate's log is at least as up to
        date as ours (§5.4.1).  A pre-vote is answered as the vote would be
        (for the term asked), but changes nothing here."""
        refusal = self._refusal(msg)
        grant = refusal is None
        self._observe(VoteCast(msg.candidate_id, msg.term, msg.pre_vote, grant,
                               refusal[0] if refusal else None, refusal[1] if refusal else ""))
        if msg.pre_vote:
            self._send(sender, RequestVoteResponse(msg.term if grant else self.term, grant, True))
            return
        if grant:
            self.voted_for = msg.candidate_id
            self._hs_dirty = True
            self.election_elapsed = 0
        self._send(sender, RequestVoteResponse(self.term, grant))

    def _refusal(self, msg: RequestVote) -> tuple[Refusal, str] | None:
        """Why `msg` is not granted, in the order a reader checks (None: granted)."""
        if msg.pre_vote:
            if msg.term <= self.term:
                return Refusal.TERM_NOT_AHEAD, f"it asks for term {msg.term}, ours is {self.term}"
            if self._in_lease():
                return Refusal.LEASE, f"heard from leader {self.leader_id} within the minimum election timeout"
        elif self.voted_for not in (None, msg.candidate_id):
            return Refusal.ALREADY_VOTED, f"voted for {self.voted_for} in term {self.term}"
        if not self.log.is_up_to_date(msg.last_log_index, msg.last_log_term):
            return Refusal.STALE_LOG, (f"its last entry {msg.last_log_index} of term {msg.last_log_term}, "
                                       f"ours {self.log.last_index} of term {self.log.last_term}")
        if not self._vote_allowed(msg):
            return Refusal.ABSTAINING, "this node lost synced entries and waits for a log through them"
        return None

    def _on_vote_response(self, sender: int, msg: RequestVoteResponse) -> None:
        expected = Role.PRE_CANDIDATE if msg.pre_vote else Role.CANDIDATE
        if self.role is not expected:
            return
        if msg.pre_vote and msg.vote_granted and msg.term != self.term + 1:
            return  # a grant from an earlier round
        self._votes[sender] = msg.vote_granted
        outcome = self._tally()
        if outcome is not None:
            self._end_round(outcome)
