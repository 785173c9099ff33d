"""Deliberate bugs ("canaries") that the simulator's checks must catch.

A check that never fails proves nothing, so each canary breaks one rule of
the paper on purpose and tests/sim/test_simulation.py demands that some seed
among the first 200 report a violation.  The core carries no switch for
them: each canary is a subclass of `RaftNode` that overrides one of its
methods with the wrong rule, and `node_class(names)` stacks the chosen ones
over the real core (they cooperate through `super()`, so any set combines).

A canary reaches into the core's internals (a private method or two), so a
refactoring of rafting/raft may leave one aiming at nothing; `_check_aims`
refuses to import this module then, naming the canary and the method, rather
than letting it fail silently as "survived 200 seeds".
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any

from rafting.raft import AppendEntriesResponse, ClusterConfig, Message, RaftNode, Ready, RequestVote, Role
from rafting.storage.segment_log import SegmentLog

# Further up to date than any real log: a vote request carrying it passes
# every log check (§5.4.1) there is.
_BEYOND_ANY_LOG = 1 << 62


class VoteWithoutLogCheck(RaftNode):
    """Grants votes without §5.4.1's check that the candidate's log is at
    least as up to date as ours: a leader may lack committed entries."""

    def step(self, sender: int, message: Message) -> None:
        if isinstance(message, RequestVote):
            message = replace(message, last_log_index=_BEYOND_ANY_LOG, last_log_term=_BEYOND_ANY_LOG)
        super().step(sender, message)


class CommitPreviousTermByCounting(RaftNode):
    """Commits an entry of an earlier term once a majority stores it, which
    Figure 8 (§5.4.2) shows can be overwritten later."""

    def _maybe_commit(self) -> None:
        super()._maybe_commit()  # commits what the rule allows
        if self.role is not Role.LEADER:
            return
        voters = self.config.voters
        matches = [pr.match for p, pr in self.progress.items() if p in voters]
        if self.id in voters:
            matches.append(self.stable_index)
        quorum = self.config.quorum()
        if len(matches) >= quorum:
            counted = sorted(matches, reverse=True)[quorum - 1]
            if counted > self.commit_index:  # the rule refused it: of an earlier term
                self._set_commit(counted)
                self._commit_news = True


class VoteNotPersisted(RaftNode):
    """Persists the term but not the vote (Figure 2 lists votedFor as
    persistent state): after a crash the node may vote twice in a term."""

    def ready(self) -> Ready:
        rd = super().ready()
        if rd.hard_state is not None:
            rd.hard_state = replace(rd.hard_state, voted_for=None)
        return rd


class ApplyBeforeDurable(RaftNode):
    """Hands out committed entries before they are durable on this node, so
    a crash can undo what was applied."""

    def _next_committed_index(self) -> int:
        return self.commit_index


class KeepConflictingEntries(RaftNode):
    """Ignores Figure 2's AppendEntries rule 3 ("if an existing entry
    conflicts with a new one, delete the existing entry and all that follow
    it"): the follower keeps entries of a deposed leader."""

    def _truncate(self, index: int) -> None:
        pass


class ConfigOnCommit(RaftNode):
    """Uses a configuration only once it is committed, where thesis §4.1 has
    it take effect the moment it is appended."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        snapshot = kwargs.get("snapshot")
        self._committed_config_index = snapshot.meta.last_included_index if snapshot is not None else 0
        super().__init__(*args, **kwargs)

    @property
    def config(self) -> ClusterConfig:
        return self.log.config_at(self._committed_config_index)

    def _set_commit(self, index: int) -> None:
        super()._set_commit(index)
        self._committed_config_index = max(self._committed_config_index, min(index, self.log.config_index))


class _LogWithConfig:
    """A view of a log that answers one configuration at every index."""

    def __init__(self, log: Any, config: ClusterConfig) -> None:
        self._log, self._config = log, config

    def config_at(self, index: int) -> ClusterConfig:
        return self._config

    def __getattr__(self, name: str) -> Any:
        return getattr(self._log, name)


class SnapshotForgetsConfig(RaftNode):
    """Records in a snapshot the configuration of the previous snapshot, not
    the one in force at its last included index (§7: the snapshot carries
    "the latest configuration as of" that index)."""

    def compact(self, index: int, data: bytes) -> None:
        log = self.log
        self.log = _LogWithConfig(log, log.config_at(log.snapshot_index))  # type: ignore[assignment]
        try:
            super().compact(index, data)
        finally:
            self.log = log


class VoteDespiteLostTail(RaftNode):
    """Votes and campaigns although its storage lost entries it may have
    acknowledged (see `RaftNode._abstaining`)."""

    def _abstaining(self) -> bool:
        return False


class IgnoreLostTail(RaftNode):
    """A leader that never believes a follower lost entries it acknowledged:
    it keeps the match index it holds and treats the rejection as stale or as
    an ordinary probe, so the follower is never re-replicated below it."""

    def _believe_lost_tail(self, sender: int, pr: Any, msg: AppendEntriesResponse) -> bool:
        return False


class EndAbstentionAtCommit(RaftNode):
    """Ends a lost-tail abstention once the node holds the leader's commit
    index, even in the term of the loss -- but an acknowledgement it sent
    before the loss may still be on its way, and the leader may later commit
    an entry counting it that this node no longer holds (lost_tail.py's
    rule (a) waits for the whole lost log instead)."""

    def _end_abstention_if_caught_up(self, last_new: int) -> None:
        if self.lost_tail_term and self.commit_index and last_new >= self.commit_index:
            self._clear_lost_tail()
        else:
            super()._end_abstention_if_caught_up(last_new)


class SyncSkippingVoter(RaftNode):
    """Writes its log without fsync although it votes (Ready.sync is only
    for learners): what it acknowledged may vanish in a power cut."""

    def ready(self) -> Ready:
        return replace(super().ready(), sync=False)


class LearnerSentUncommitted(RaftNode):
    """Streams a learner the whole log, uncommitted entries too, which the
    learner writes without fsync -- harmless only while it stays a learner."""

    def _horizon(self, peer: int, pr: Any) -> int:
        return self.log.last_index


CANARIES: dict[str, type[RaftNode]] = {
    "vote_without_log_check": VoteWithoutLogCheck,
    "commit_previous_term_by_counting": CommitPreviousTermByCounting,
    "vote_not_persisted": VoteNotPersisted,
    "apply_before_durable": ApplyBeforeDurable,
    "keep_conflicting_entries": KeepConflictingEntries,
    "config_on_commit": ConfigOnCommit,
    "snapshot_forgets_config": SnapshotForgetsConfig,
    "vote_despite_lost_tail": VoteDespiteLostTail,
    "ignore_lost_tail": IgnoreLostTail,
    "end_abstention_at_commit": EndAbstentionAtCommit,
    "sync_skipping_voter": SyncSkippingVoter,
    "learner_sent_uncommitted": LearnerSentUncommitted,
}


class MarkerWrittenLate(SegmentLog):
    """A storage canary (issue 16 item 1's bug): the synced marker is
    written only by the next sync, so a truncation, a reset or a compaction
    leaves it claiming bytes the log no longer holds until then -- a crash in
    that window restarts the node believing it lost synced records."""

    _syncing = False

    def sync(self) -> None:
        self._syncing = True
        try:
            super().sync()
        finally:
            self._syncing = False

    def _marker_write(self, value: Any, durable: bool = False) -> None:
        if self._syncing:
            super()._marker_write(value, durable)


# Canaries in the storage rather than the core: the simulator's real disk
# (rafting/sim/real_disk.py) runs its log as this class instead.
STORAGE_CANARIES: dict[str, type[SegmentLog]] = {
    "marker_written_late": MarkerWrittenLate,
}
ALL_CANARIES = sorted(CANARIES.keys() | STORAGE_CANARIES.keys())


def storage_canary(names: frozenset[str]) -> type[SegmentLog] | None:
    chosen = sorted(names & STORAGE_CANARIES.keys())
    if len(chosen) > 1:
        raise ValueError(f"at most one storage canary at a time, not {chosen}")
    return STORAGE_CANARIES[chosen[0]] if chosen else None


@functools.cache
def node_class(names: frozenset[str] = frozenset()) -> type[RaftNode]:
    """`RaftNode` with the named canaries of the core switched on (storage
    canaries are the disk's: `storage_canary`)."""
    unknown = names - CANARIES.keys() - STORAGE_CANARIES.keys()
    if unknown:
        raise ValueError(f"unknown canaries {sorted(unknown)}; known: {ALL_CANARIES}")
    names = names & CANARIES.keys()
    if not names:
        return RaftNode
    chosen = sorted(names)
    return type(f"RaftNodeWith_{'_and_'.join(chosen)}", tuple(CANARIES[n] for n in chosen), {})


def _check_aims() -> None:
    """Every method a canary overrides must still exist in the core."""
    for name, cls in CANARIES.items():
        for attr in vars(cls):
            if attr.startswith("__") and attr != "__init__":
                continue
            if not hasattr(RaftNode, attr):
                raise ImportError(f"canary {name} overrides RaftNode.{attr}, which the core no longer has: "
                                  f"re-aim it at the method that now holds that rule")
    for name, log_cls in STORAGE_CANARIES.items():
        for attr in vars(log_cls):
            if not attr.startswith("_") or attr.startswith("__") or attr == "_syncing":
                continue
            if not hasattr(SegmentLog, attr):
                raise ImportError(f"canary {name} overrides SegmentLog.{attr}, which the storage no longer has")


_check_aims()
