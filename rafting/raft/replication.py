"""Log replication and commit: both ends of AppendEntries (§5.3, §5.4.2).

The leader appends, then streams AppendEntries to each follower under flow
control (progress.py: PROBE one message at a time until the logs match,
then REPLICATE up to `max_inflight` unanswered, batched by entries and
bytes); a follower too far behind gets the snapshot instead (snapshots.py).
Rejections back off a whole conflicting term per round trip ("fast
backtracking").  The leader commits the highest index held durably by a
majority of voters -- only an entry of its own term, by counting (Figure 8)
-- and counts itself only once its own disk holds the entry.  Heartbeats go
every `heartbeat_ticks`; a heartbeat also notices lost messages.

A learner is sent committed entries only (`_horizon`), at the leader's
next tick after they commit: it counts towards no quorum, so an
uncommitted entry is of no use to it, and one AppendEntries per commit --
entries and commit index together -- replaces an append now and a commit
notice later: half the messages of a large
swarm, whose leader spends most of its time on its followers' sockets.  A
learner's log is thus always a prefix of the committed log; it never has
a suffix to truncate.

The follower's side is Figure 2's AppendEntries receiver: match
prevLogIndex/prevLogTerm, delete a conflicting suffix, append, and follow
the leader's commit index as far as the entries it now shares.
"""

from __future__ import annotations

from rafting.raft.messages import AppendEntries, AppendEntriesResponse, Entry, EntryKind
from rafting.raft.observations import AppendRejected, LogTruncated
from rafting.raft.progress import Mode, Progress
from rafting.raft.state import NodeState, Role
from rafting.raft.errors import NotLeader


class Replication(NodeState):
    def _tick_leader(self) -> None:
        if self._commit_news:
            # Tell followers with nothing else coming that the commit moved,
            # so they apply within a tick of the leader, and send learners
            # what was committed.  Waiting for the tick lets the next
            # AppendEntries carry it instead, under load -- and keeps the
            # leader's own apply, which ends a proposal's commit latency,
            # ahead of a hundred learners' sockets.
            self._commit_news = False
            learners = self.config.learners
            for peer, pr in self.progress.items():
                if pr.mode is not Mode.REPLICATE:
                    continue
                if pr.next <= self._horizon(peer, pr):
                    if peer in learners:
                        self._send_append(peer)
                elif not pr.inflight and pr.commit_sent < min(self.commit_index, pr.match):
                    self._tell_commit(peer, pr)
        self.heartbeat_elapsed += 1
        self.election_elapsed += 1
        self._tick_transfer()
        if self.election_elapsed >= self.settings.election_ticks_min:
            self.election_elapsed = 0
            if self.settings.check_quorum and not self.settings.adaptive_timeout and not self._quorum_active():
                self._become_follower(self.term, None)
                return
        if self.settings.check_quorum and self.settings.adaptive_timeout and not self._quorum_heard():
            self._become_follower(self.term, None)
            return
        if self.heartbeat_elapsed >= self.settings.heartbeat_ticks:
            self.heartbeat_elapsed = 0
            learners = self.config.learners
            # A learner answers late when it is starved of CPU (nice 19 among a
            # hundred agents), not only when a message was lost: it is given an
            # election timeout's worth of heartbeats before it is probed again.
            patient = max(1, self.settings.election_ticks_max // self.settings.heartbeat_ticks)
            for peer, pr in self.progress.items():
                stalled = pr.mode is Mode.REPLICATE and pr.inflight and not pr.progressed
                pr.idle_beats = pr.idle_beats + 1 if stalled else 0
                if stalled and pr.idle_beats >= (patient if peer in learners else 1):
                    pr.probe(pr.match + 1)  # a message may have been lost: probe from what we know
                    pr.paused = True  # ... asked below, as an unanswered probe is
                if pr.mode is Mode.PROBE and pr.paused and pr.next > self.log.snapshot_index:
                    # A probe is asked bare; the entries follow its answer.  A
                    # follower that is slow rather than deaf would otherwise be
                    # sent all of them again while the first copies still wait
                    # in the leader's queue to it: at 100 agents that grew the
                    # leader by 17 MB a second.
                    self._bare_append(peer, pr.next - 1)
                    pr.progressed = pr.sent = False
                    continue
                if peer in learners and pr.mode is Mode.REPLICATE:
                    # A learner never campaigns, so a heartbeat only tells it the
                    # commit index -- which the committed entries we send it carry --
                    # and that we still lead: once an election timeout is enough.  At
                    # 10 frames/s and a beat every 50 ms this halves what a hundred
                    # learners are sent (and answer).
                    pr.quiet_beats = 0 if pr.sent else pr.quiet_beats + 1
                    if pr.quiet_beats < patient:
                        pr.sent = pr.progressed = False
                        continue
                    pr.quiet_beats = 0
                pr.progressed = False
                pr.paused = False
                self._send_append(peer, heartbeat=True)
                pr.sent = False

    def _propose(self, kind: EntryKind, data: bytes) -> int:
        if self.role is not Role.LEADER:
            raise NotLeader(self.leader_id)
        if self.transfer_target is not None:
            raise NotLeader(self.transfer_target, "leadership is being transferred")
        return self._append(kind, data)

    def _append(self, kind: EntryKind, data: bytes) -> int:
        entry = Entry(self.log.last_index + 1, self.term, kind, data)
        voters = self.config.voters
        self.log.append(entry)
        self._out_entries.append(entry)
        self._broadcast_due = True
        if kind is EntryKind.CONFIG:
            self._reconcile_progress()
            for peer in self.config.voters - voters - {self.id}:
                # A learner's acknowledgements were not fsynced (Ready.sync):
                # as a voter it counts only from its promotion on.
                self.progress[peer].counts_from = entry.index
            # A new quorum may already hold an earlier entry of this term.  Any
            # other entry moves no commit until it is durable somewhere
            # (`advance` counts the leader's own disk once it holds it).
            self._maybe_commit()
        return entry.index

    def _maybe_commit(self) -> None:
        """§5.3/§5.4.2: the highest index stored on a majority of voters is
        committed -- if it is of the current term (Figure 8)."""
        voters, progress = self.config.voters, self.progress
        matches = [pr.match if pr.match >= pr.counts_from else 0
                   for pr in (progress.get(p) for p in voters) if pr is not None]
        if self.id in voters:
            matches.append(self.stable_index)  # count ourselves only once durable
        if len(matches) < self.config.quorum():
            return
        matches.sort(reverse=True)
        candidate = matches[self.config.quorum() - 1]
        if candidate <= self.commit_index:
            return
        if self.log.term_at(candidate) != self.term:
            return
        self._set_commit(candidate)
        self._commit_news = True  # at the next tick, the learners get what was committed
        self._hand_over_if_removed(voters)

    def _send_append(self, peer: int, heartbeat: bool = False) -> None:
        pr = self.progress[peer]
        if pr.mode is Mode.SNAPSHOT or pr.next <= self.log.snapshot_index:
            self._send_snapshot_chunk(peer, pr, resend=heartbeat)
            return
        last = self._horizon(peer, pr)
        if pr.mode is Mode.PROBE and pr.paused and not heartbeat:
            return
        if pr.mode is Mode.REPLICATE and len(pr.inflight) >= self.settings.max_inflight and not heartbeat:
            return
        if pr.next > last + 1:
            pr.next = last + 1
        if not heartbeat and pr.mode is Mode.REPLICATE and pr.next > last:
            return
        if heartbeat and pr.mode is Mode.REPLICATE and (pr.inflight or pr.next > last):
            # A bare heartbeat at what the follower surely has.
            self._tell_commit(peer, pr)
            return
        prev = pr.next - 1
        entries = self._batch(pr.next, last)
        self._send(peer, AppendEntries(
            self.term, self.id, prev, self.log.term_of(prev), tuple(entries), self.commit_index))
        pr.sent = True
        pr.commit_sent = max(pr.commit_sent, min(self.commit_index, prev + len(entries)))
        if pr.mode is Mode.PROBE:
            pr.paused = True
        elif entries:
            pr.next = entries[-1].index + 1
            pr.inflight.append(entries[-1].index)
        if pr.mode is Mode.REPLICATE and pr.next <= last and len(pr.inflight) < self.settings.max_inflight:
            self._send_append(peer)

    def _horizon(self, peer: int, pr: Progress) -> int:
        """The last index `peer` may be sent: the whole log for a voter, the
        committed log for a learner -- or what it was sent already (a voter
        just demoted keeps what it has; nothing is taken back)."""
        if peer in self.config.learners:
            return max(self.commit_index, pr.next - 1)
        return self.log.last_index

    def _tell_commit(self, peer: int, pr: Progress) -> None:
        """A bare heartbeat at what the follower surely has, carrying the
        commit index as far as that goes."""
        prev = max(pr.match, self.log.snapshot_index)
        pr.commit_sent = max(pr.commit_sent, self._bare_append(peer, prev))
        pr.sent = True

    def _bare_append(self, peer: int, prev: int) -> int:
        """An AppendEntries without entries at `prev` (a heartbeat, or a
        probe), carrying the commit index as far as `prev`; returns that."""
        commit = min(self.commit_index, prev)
        self._send(peer, AppendEntries(self.term, self.id, prev, self.log.term_of(prev), (), commit))
        return commit

    def _batch(self, start: int, last: int) -> list[Entry]:
        s = self.settings
        entries = self.log.slice(start, min(last, start + s.max_entries_per_message - 1) + 1)
        size = 0
        for n, entry in enumerate(entries):
            size += len(entry.data)
            if size > s.max_bytes_per_message and n > 0:
                return entries[:n]
        return entries

    def _on_append_response(self, sender: int, msg: AppendEntriesResponse) -> None:
        pr = self.progress.get(sender)
        if self.role is not Role.LEADER or pr is None:
            return
        pr.recent_active = True
        pr.heard_at = self.now
        if msg.success:
            if pr.acknowledge(msg.match_index):
                if pr.mode is Mode.PROBE:
                    pr.mode = Mode.REPLICATE
                    pr.paused = False
                if sender in self.config.voters:  # a learner's match commits nothing
                    self._maybe_commit()
                    if self.role is not Role.LEADER:
                        return
            elif pr.mode is Mode.PROBE:
                pr.paused = False
            if pr.mode is Mode.SNAPSHOT:
                return
            self._transfer_if_caught_up(sender)
            if pr.next <= self._horizon(sender, pr):
                self._send_append(sender)
            elif pr.commit_sent < min(self.commit_index, pr.match):
                self._commit_news = True  # it answered after the commit moved: tell it at the next tick
            return
        if pr.mode is Mode.SNAPSHOT:
            return
        if self._believe_lost_tail(sender, pr, msg):
            return
        if msg.match_index <= pr.match:
            return  # stale: we already know it has more than that
        if pr.mode is Mode.PROBE and msg.match_index != pr.next - 1:
            return  # an answer to an older probe
        # §5.3 fast backtracking: skip the follower's whole conflicting term.
        if msg.conflict_term == 0:
            nxt = msg.conflict_index
        else:
            ours = self.log.last_index_of_term(msg.conflict_term)
            nxt = ours + 1 if ours is not None else msg.conflict_index
        pr.probe(min(nxt, msg.match_index))
        self._send_append(sender)

    def _hear_from_leader(self, leader: int) -> None:
        if self.role is not Role.FOLLOWER:
            self._become_follower(self.term, leader)  # §5.2: a candidate meets the leader
        self.leader_id = leader
        self.election_elapsed = 0
        self._adapt_timeout(leader)

    def _on_append(self, sender: int, msg: AppendEntries) -> None:
        """Figure 2 AppendEntries receiver."""
        if self.role is Role.LEADER:
            return  # impossible: one leader per term
        self._hear_from_leader(sender)
        prev, prev_term, entries = msg.prev_log_index, msg.prev_log_term, msg.entries
        if prev < self.log.snapshot_index:
            # Everything up to our snapshot is committed, so it matches.
            skip = self.log.snapshot_index - prev
            if skip >= len(entries):
                self._send(sender, AppendEntriesResponse(self.term, True, self.log.snapshot_index))
                return
            prev, prev_term, entries = self.log.snapshot_index, self.log.snapshot_term, entries[skip:]
        # 2. Reply false if log doesn't contain an entry at prevLogIndex whose term matches.
        ours = self.log.term_at(prev)
        if ours != prev_term:
            self._observe(AppendRejected(sender, msg.term, prev, prev_term, ours, self.log.last_index))
            if ours is None:
                hint = AppendEntriesResponse(self.term, False, prev, 0, self.log.last_index + 1)
            else:
                hint = AppendEntriesResponse(self.term, False, prev, ours, self.log.first_index_of_term(prev))
            self._send(sender, hint)
            return
        # 3./4. Delete a conflicting entry and all that follow; append new ones.
        for n, entry in enumerate(entries):
            existing = self.log.term_at(entry.index)
            if existing == entry.term:
                continue
            if existing is not None:
                self._observe(LogTruncated(entry.index, self.log.last_index, existing, entry.term, sender))
                self._truncate(entry.index)
            for new in entries[n:]:
                if new.index == self.log.last_index + 1:
                    self.log.append(new)
                    self._out_entries.append(new)
            break
        # 5. commitIndex = min(leaderCommit, index of last new entry).
        last_new = prev + len(entries)
        if msg.leader_commit > self.commit_index:
            upto = min(msg.leader_commit, last_new)
            if upto > self.commit_index:
                self._set_commit(upto)
        self._end_abstention_if_caught_up(last_new)
        self._send(sender, AppendEntriesResponse(self.term, True, last_new))

    def _truncate(self, index: int) -> None:
        self.log.truncate_from(index)
        self.stable_index = min(self.stable_index, index - 1)
        self._out_entries = [e for e in self._out_entries if e.index < index]
        if self._out_truncate is None or index < self._out_truncate:
            self._out_truncate = index
