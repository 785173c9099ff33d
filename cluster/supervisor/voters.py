"""Keeping the voting set at its size: the supervisor's membership policy.

A large swarm runs a few Raft voters (`voters`, 5 by default) and makes
every other agent a learner, which receives and applies the whole log but
counts towards no quorum (thesis §4.2.1).  When a voter is removed, or stays
down longer than the grace (`grace_s`: it follows the Raft timing), the
supervisor replaces it:

1. demote the down voter to a learner -- it keeps receiving the log, so if
   it comes back it is a learner like any other;
2. once that is committed, promote the most caught-up live learner -- only
   one that is caught up: it holds what the leader had committed
   CAUGHT_UP_S ago, so the little it lacks comes in one AppendEntries.
   The promoted node raises its own CPU priority when it learns it votes
   (rafting/agent/node.py: a learner runs at nice 19).

One single-server change at a time (thesis §4.1), each waiting for the
previous one to commit (the core refuses otherwise).  Demoting first means
no change ever depends on the promotee.  A demotion is committed by the
live voters alone: L live voters of V that commit are a majority of V, so
of V - 1 too.  A promotion is asked only while the live voters alone are a
majority of the larger set, and the promotee counts only from its promotion
entry on (it syncs its log first).  Promoting first, with 2 of 5 voters
down, made 6 voters (quorum 4) of which 4 were up: a lagging promotee, still
at nice 19, was needed for every commit, even of the next change -- if it
lagged, died or was cut off, a working cluster stalled.  A dead voter is
demoted only when a learner is there to take its place (or the set is over
its size), so a small swarm without learners keeps its voters as they are.

`plan()` is the pure policy (tests/cluster/test_cluster_voters.py);
`VoterKeeper` feeds it what the supervisor sees and carries its decisions
out through the leader's admin port, recording `promote` and `demote`
events in events.csv.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

GRACE_S = 1.0
"""A voter down (its process gone, or silent to the leader) this long is
replaced -- or GRACE_ELECTIONS of the longest election timeouts if that is
longer (`grace_s`): so a restart or a short pause does not churn the
membership, while a dead voter is replaced within a dozen frames."""
GRACE_ELECTIONS = 3
"""... as the learner silence bound does (rafting/agent/telemetry.py): with
slower Raft timing a voter is named silent later, and a restart takes
longer to be heard from."""

CAUGHT_UP_S = 0.5
"""A learner is caught up, and may be promoted, when it holds everything
the leader had committed this long ago.  A learner is sent what is
committed at the leader's next tick; at 30 agents on two busy cores the
slowest of 25 learners was 2 entries (0.22 s) behind the commit index at
the 90th percentile, 0.75 s at the 99th (the one promoted is the most
caught up).  A bound in time, not in entries: under agent control a frame
is one entry per agent."""

RETRY_S = 2.0
"""How long a change we asked for may take to show in the leader's status
before the keeper plans again."""

STEP_S = 0.2
"""The keeper looks at the membership at most this often (a View of a
hundred members is no work to do fifty times a second; GRACE_S is counted
in seconds)."""


@dataclass(frozen=True)
class Change:
    op: str  # "promote" or "demote"
    node: int
    detail: str


@dataclass(frozen=True)
class View:
    """What the leader says of the membership, and who is down since when."""

    voters: frozenset[int]
    learners: frozenset[int]
    match: dict[int, int]  # the leader's match index per follower
    down_since: dict[int, float]  # node -> when it was first seen down
    now: float
    leader: int
    pending: bool = False  # a membership change is appended but not committed
    joining: frozenset[int] = frozenset()  # nodes whose join is still under way: not ours to promote
    commit: int = 0  # the leader's commit index
    caught_up: int = 0  # the index a learner must hold to be promoted (the commit CAUGHT_UP_S ago)


def grace_s(raft) -> float:
    """The grace of a run whose [raft] table is `raft` (RaftTable)."""
    return max(GRACE_S, GRACE_ELECTIONS * raft.election_max_ms / 1000)


FULL = "the voting set is full"


def promotion_blocked(view: View, size: int, node: int) -> str | None:
    """Why `node` may not be promoted now, or None if it may."""
    down = {n for n in view.down_since if n != view.leader}
    if node not in view.learners:
        return f"node {node} is not a learner"
    if node in down:
        return f"node {node} is down"
    if len(view.voters) >= size:
        return f"{FULL} ({len(view.voters)} voters)"
    if view.match.get(node, -1) < view.caught_up:
        return (f"node {node} is not caught up (it holds index {view.match.get(node, 0)}; the leader had committed "
                f"{view.caught_up} {CAUGHT_UP_S:g} s ago, {view.commit} now)")
    live = len(view.voters - down)
    if live < (len(view.voters) + 1) // 2 + 1:
        return (f"{live} live voters of {len(view.voters)} would not be a majority of {len(view.voters) + 1} "
                f"without the promotee")
    return None


def plan(view: View, size: int, grace: float = GRACE_S) -> Change | None:
    """The next single-server change that brings the voting set back to
    `size` live voters, or None: demote a long-down voter first, then
    promote the most caught-up live learner."""
    if view.pending:
        return None  # thesis §4.1: one change at a time
    down = {n for n in view.down_since if n != view.leader}
    long_down = sorted(n for n in view.voters & down if view.now - view.down_since[n] >= grace)
    learners = sorted(view.learners - down - view.joining, key=lambda n: (-view.match.get(n, -1), n))
    ready = [n for n in learners if view.match.get(n, -1) >= view.caught_up]
    if long_down and (ready or len(view.voters) > size) and len(view.voters) > 1:
        victim = long_down[0]
        return Change("demote", victim, f"voter {victim} demoted to learner (down for "
                                        f"{view.now - view.down_since[victim]:.1f} s; "
                                        f"{len(view.voters - down)} live voters)")
    if ready and promotion_blocked(view, size, ready[0]) is None:
        learner = ready[0]
        return Change("promote", learner, f"learner {learner} promoted to voter ({len(view.voters)} voters, "
                                          f"{size} wanted; match {view.match.get(learner, 0)}, "
                                          f"commit {view.commit})")
    return None


def target_size(voters_setting: int, members: int) -> int:
    """The size of the voting set to keep: the `voters` setting, or by
    default every member up to 5 (so a small swarm that grows by joins
    promotes its new agents, as before learners existed)."""
    return voters_setting or min(members, 5)


@dataclass
class VoterKeeper:
    """The supervisor's side: watch, plan, ask the leader, record."""

    voters_setting: int  # ClusterSettings.voters (0: the default)
    grace: float = GRACE_S
    down_since: dict[int, float] = field(default_factory=dict)
    joining: set[int] = field(default_factory=set)  # the supervisor's join decides for these
    every: float = STEP_S
    caught_up_s: float = CAUGHT_UP_S
    _asked: tuple[Change, float] | None = None
    _stepped: float | None = None  # when step last looked
    _commits: deque[tuple[float, int]] = field(default_factory=deque)  # (when, the leader's commit), recent

    @classmethod
    def for_settings(cls, settings) -> VoterKeeper:
        return cls(settings.cluster.voters, grace=grace_s(settings.raft))

    def size(self, view: View) -> int:
        return target_size(self.voters_setting, len(view.voters | view.learners))

    def wants_voter(self, sup) -> bool:
        """Should a node that has just joined be promoted?"""
        view = self.view(sup)
        return view is None or len(view.voters) < self.size(view)

    def view(self, sup) -> View | None:
        leader = sup.nodes.get(sup.leader) if sup.leader is not None else None
        st = leader.status if leader is not None else {}
        if "voters" not in st:
            return None
        now = time.monotonic()
        members = set(st["voters"]) | set(st.get("learners", ()))
        silent = set(st.get("silent", ()))
        for n in members:
            node = sup.nodes.get(n)
            is_down = node is None or not node.running or n in silent
            if is_down:
                self.down_since.setdefault(n, now)
            else:
                self.down_since.pop(n, None)
        for n in list(self.down_since):
            if n not in members:
                del self.down_since[n]
        commit = st.get("commit", 0)
        return View(frozenset(st["voters"]), frozenset(st.get("learners", ())),
                    {int(k): v for k, v in st.get("progress", {}).items()}, dict(self.down_since), now,
                    st["id"], pending=st.get("config_index", 0) > commit,
                    joining=frozenset(self.joining), commit=commit, caught_up=self._caught_up(now, commit))

    def _caught_up(self, now: float, commit: int) -> int:
        """The leader's commit index CAUGHT_UP_S ago (what was committed
        stays committed, whoever leads now).  Before there is a sample that
        old, the oldest there is: a stricter bound, for a moment."""
        commits = self._commits
        commits.append((now, commit))
        while len(commits) > 1 and commits[1][0] <= now - self.caught_up_s:
            commits.popleft()
        return commits[0][1]

    def step(self, sup) -> None:
        """Called when a poll round has brought the leader's status (it looks
        at most every `every` seconds)."""
        now = time.monotonic()
        if self._stepped is not None and now - self._stepped < self.every:
            return
        self._stepped = now
        view = self.view(sup)
        if view is None:
            return
        if self._asked is not None:
            change, at = self._asked
            done = (change.node in view.voters) if change.op == "promote" else (change.node not in view.voters)
            if not done and view.now - at < RETRY_S:
                return
            self._asked = None
        change = plan(view, self.size(view), self.grace)
        if change is None:
            return
        self._asked = (change, view.now)
        sup._spawn(self._ask(sup, change, view.leader))

    async def _ask(self, sup, change: Change, leader: int) -> None:
        answer = await sup._admin(leader, {"op": change.op, "id": change.node})
        if "error" in answer:
            log.info("%s %d refused: %s", change.op, change.node, answer["error"])
            self._asked = None
            return
        sup._record(change.op, change.node, change.detail)
