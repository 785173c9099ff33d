"""Raft's safety properties, checked as the simulated world moves.

Each check is incremental -- it looks only at what just changed -- so it can
run after every single step:
- Election Safety: at most one leader per term (§5.2).
- Log Matching (§5.3): an (index, term) pair names one entry, with one
  predecessor term, across every log that ever held it.  By induction, two
  logs that share an (index, term) share everything before it.
- Leader Completeness (§5.4): a new leader holds every entry committed so far
  in earlier terms; and, the inductive form that catches Figure 8 at the
  moment of the wrong commit: when an entry is committed, no voter lacking
  it has a log as up to date as a quorum of its configuration's (§5.4.1),
  so no voter lacking it could ever be elected.
- State Machine Safety (§5.4.3): no two nodes apply different entries at one
  index, and their state digests agree at every index.
- Commit indexes never go back within a node's life; a follower acknowledges
  an index only if its entry there is the leader's.
- Durability: the persisted term never goes back, a persisted vote is never
  changed within its term, a vote is persisted before it is granted, and an
  entry is durable on a node before that node applies it -- or, on a
  learner, which writes its log without fsync (Ready.sync), written and
  committed.  Only a node that is no voter skips the sync.
- Learners: a leader sends a learner committed entries only (so a learner's
  unsynced log holds nothing a quorum depends on).
- Membership (§6): a node's configuration is the latest one in its log (or
  its snapshot's), and a snapshot records the configuration committed as of
  its index.
"""

from __future__ import annotations

import bisect
import math

from rafting.raft import AppendEntries, AppendEntriesResponse, ClusterConfig, EntryKind, RequestVoteResponse
from rafting.raft.codec import decode_config_bytes


class Violation(AssertionError):
    pass


class Checker:
    def __init__(self, world) -> None:
        self.world = world
        self.leaders: dict[int, int] = {}  # term -> leader id
        self.entries: dict[tuple[int, int], tuple] = {}  # (index, term) -> (kind, data, prev term)
        self.committed: dict[int, tuple] = {}  # index -> (term, kind, data)
        self.commit_terms: dict[int, int] = {}  # index -> term in which it was first committed
        self.committed_configs: list[tuple[int, ClusterConfig]] = []  # sorted by index
        self.max_commit = 0
        self.applied_at: dict[int, tuple] = {}  # index -> (term, data)
        self.digests: dict[int, bytes] = {}  # index -> state digest after applying it
        self._commit: dict[tuple[int, int], int] = {}  # (node, incarnation) -> commit index
        self._was_leader: dict[int, int] = {}  # node -> term it last led
        self.elections = 0

    def fail(self, what: str) -> None:
        raise Violation(f"seed {self.world.seed}, tick {self.world.now}: {what}")

    # --- hooks called by the world ------------------------------------------

    def booted(self, node) -> None:
        self._check_config(node)
        self._check_digest(node)

    def restored(self, node) -> None:
        self._check_digest(node)

    def appending(self, node, entries) -> None:
        log = node.raft.log
        for entry in entries:
            key = (entry.index, entry.term)
            prev_term = log.term_at(entry.index - 1)
            seen = self.entries.get(key)
            here = (entry.kind, entry.data, prev_term)
            if seen is None:
                self.entries[key] = here
            elif seen != here:
                self.fail(f"log matching: node {node.id} holds ({entry.index}, {entry.term}) "
                          f"as {here}, another log as {seen}")

    def wrote_unsynced(self, node, entries) -> None:
        """A Ready with `sync` False was persisted: only a non-voter may.
        (So an entry written but not synced was written by a learner.)"""
        if node.raft.id in node.raft.config.voters:
            self.fail(f"node {node.id}, a voter, writes entries {entries[0].index}..{entries[-1].index} "
                      f"without syncing them")

    def applying(self, node, entry) -> None:
        if node.disk.holds(entry):
            return
        written = node.disk.term_at(entry.index) == entry.term  # by a learner: see wrote_unsynced
        if not written or node.raft.commit_index < entry.index:
            self.fail(f"node {node.id} applies entry {entry.index} before it is durable")

    def applied(self, node, entry) -> None:
        mine = (entry.term, entry.data)
        seen = self.applied_at.setdefault(entry.index, mine)
        if seen != mine:
            self.fail(f"state machine safety: node {node.id} applied {mine} at {entry.index}, another node {seen}")
        self._check_digest(node)

    def saving_snapshot(self, node, snap) -> None:
        meta = snap.meta
        if meta.last_included_index > self.max_commit:
            self.fail(f"node {node.id} snapshots uncommitted index {meta.last_included_index}")
        expected = self.config_at(meta.last_included_index)
        if meta.config != expected:
            self.fail(f"node {node.id} snapshot at {meta.last_included_index} records config "
                      f"{_fmt(meta.config)}, but {_fmt(expected)} was committed as of it")

    def saving_hard_state(self, node, hs) -> None:
        old = node.disk.hard_state
        if hs.term < old.term:
            self.fail(f"node {node.id} persists term {hs.term} after {old.term}")
        if hs.term == old.term and old.voted_for is not None and hs.voted_for != old.voted_for:
            self.fail(f"node {node.id} changes its persisted vote in term {hs.term}: "
                      f"{old.voted_for} -> {hs.voted_for}")

    def sending(self, node, dst, msg) -> None:
        if isinstance(msg, AppendEntries) and msg.entries and dst in node.raft.config.learners:
            if msg.entries[-1].index > node.raft.commit_index:
                self.fail(f"leader {node.id} sends learner {dst} entry {msg.entries[-1].index}, "
                          f"past its commit index {node.raft.commit_index}")
        if isinstance(msg, AppendEntriesResponse) and msg.success:
            # An acknowledgement promises that our log matches the leader's up to match_index.
            leader = self.world.nodes.get(dst)
            mine = node.raft.log.term_at(msg.match_index)
            # (Not if a later message of the same batch moved us to a newer
            # term: that leader's entries may since have replaced ours.)
            if (leader is not None and leader.raft is not None and leader.raft.term == msg.term
                    and node.raft.term == msg.term and mine is not None):
                theirs = leader.raft.log.term_at(msg.match_index)
                if theirs is not None and theirs != mine:
                    self.fail(f"node {node.id} acknowledges index {msg.match_index} to leader {dst} holding "
                              f"term {mine} there, the leader term {theirs}")
        if isinstance(msg, RequestVoteResponse) and msg.vote_granted and not msg.pre_vote:
            # Figure 2: votedFor is on stable storage before the grant leaves --
            # or a later term is, which rules out a second vote in msg.term as
            # surely (a node never votes in a term below its own).  That happens
            # when one batch grants the vote and then meets a later term: the
            # Ready persists only the newest hard state (seed 32670).
            hs = node.disk.hard_state
            if (hs.term, hs.voted_for) != (msg.term, dst) and hs.term <= msg.term:
                self.fail(f"node {node.id} grants its term-{msg.term} vote to {dst} "
                          f"with ({hs.term}, {hs.voted_for}) on disk")

    def after_step(self, node) -> None:
        raft = node.raft
        if raft is None:
            return
        key = (node.id, node.incarnation)
        old = self._commit.get(key, 0)
        if raft.commit_index < old:
            self.fail(f"node {node.id} commit index went back {old} -> {raft.commit_index}")
        if raft.commit_index > old:
            self._commit[key] = raft.commit_index
            self._record_commits(node, old, raft.commit_index)
            if raft.role.value == "leader":
                self._check_commit_safe(raft.commit_index)
        if raft.role.value == "leader" and self._was_leader.get(node.id) != raft.term:
            self._was_leader[node.id] = raft.term
            self._new_leader(node)
        self._check_config(node)

    # --- the properties -----------------------------------------------------

    def _new_leader(self, node) -> None:
        term = node.raft.term
        other = self.leaders.setdefault(term, node.id)
        if other != node.id:
            self.fail(f"election safety: nodes {other} and {node.id} both lead term {term}")
        self.elections += 1
        log = node.raft.log
        for index in range(log.snapshot_index + 1, self.max_commit + 1):
            if self.commit_terms[index] >= term:
                break  # committed in this term or later: a late leader of an old term needs not have it
            term_here = log.term_at(index)
            if term_here != self.committed[index][0]:
                self.fail(f"leader completeness: leader {node.id} of term {term} has term {term_here} "
                          f"at committed index {index}, committed was term {self.committed[index][0]}")

    def _check_commit_safe(self, index: int) -> None:
        term = self.committed[index][0]
        views = {i: _log_view(n) for i, n in self.world.nodes.items()}
        # A node that lost acknowledged entries never campaigns, and votes
        # only for a log at least as up to date as the one it lost
        # (rafting/raft/lost_tail.py); (inf, inf) where it cannot tell.
        lost = {} if "vote_despite_lost_tail" in self.world.canaries else {
            i: (n.lost_tail[2], n.lost_tail[1]) if n.lost_tail[1] else (math.inf, math.inf)
            for i, n in self.world.nodes.items() if n.abstaining}
        for x, (x_last, x_term, x_has, config, x_base) in views.items():
            if x not in config.voters or index <= x_base or x_has(index) == term or x in lost:
                continue
            electors = [v for v in config.voters if v in views
                        and (x_term, x_last) >= (views[v][1], views[v][0])
                        and (x_term, x_last) >= lost.get(v, (0, 0))]
            if len(electors) >= config.quorum():
                self.fail(f"committed entry {index} (term {term}) is unsafe: node {x} lacks it, "
                          f"yet its log is as up to date as those of {sorted(electors)}, a quorum")

    def _record_commits(self, node, old: int, new: int) -> None:
        log = node.raft.log
        for index in range(max(old, log.snapshot_index) + 1, new + 1):
            entry = log.entry(index)
            mine = (entry.term, entry.kind, entry.data)
            seen = self.committed.get(index)
            if seen is None:
                if index != self.max_commit + 1:
                    self.fail(f"node {node.id} commits {index} while only {self.max_commit} are known committed")
                self.committed[index] = mine
                self.commit_terms[index] = node.raft.term
                self.max_commit = index
                if entry.kind is EntryKind.CONFIG:
                    self.committed_configs.append((index, decode_config_bytes(entry.data)))
            elif seen != mine:
                self.fail(f"node {node.id} commits {mine} at {index}, another node committed {seen}")

    def _check_digest(self, node) -> None:
        sm = node.sm
        if sm.index == 0:
            return
        seen = self.digests.setdefault(sm.index, sm.digest)
        if seen != sm.digest:
            self.fail(f"state machine safety: node {node.id} state at {sm.index} differs from another node's")

    def _check_config(self, node) -> None:
        raft = node.raft
        if raft.config != raft.log.config:
            self.fail(f"node {node.id} runs config {_fmt(raft.config)} while its log's latest is "
                      f"{_fmt(raft.log.config)} (a configuration takes effect when appended)")

    def config_at(self, index: int) -> ClusterConfig:
        pos = bisect.bisect_right(self.committed_configs, index, key=lambda c: c[0]) - 1
        return self.committed_configs[pos][1] if pos >= 0 else self.world.bootstrap


def _log_view(node):
    """(last index, last term, term_at, config, snapshot index) of a node's
    log: in memory if it runs, on disk if it is down."""
    if node.raft is not None:
        log = node.raft.log
        return log.last_index, log.last_term, log.term_at, log.config, log.snapshot_index
    disk = node.disk
    base, base_term = disk.snapshot_index, disk.snapshot.meta.last_included_term if disk.snapshot else 0

    def term_at(index):
        if index == base:
            return base_term
        pos = index - base - 1
        return disk.entries[pos].term if 0 <= pos < len(disk.entries) else None

    last = base + len(disk.entries)
    config = node.last_config
    return last, term_at(last), term_at, config, base


def _fmt(config: ClusterConfig) -> str:
    return f"voters {sorted(config.voters)} learners {sorted(config.learners)}"
