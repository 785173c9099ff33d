"""Keeping the voting set at its size: the supervisor's membership policy.

A large swarm runs a few Raft voters (`voters`, 5 by default) and makes
every other agent a learner, which receives and applies the whole log but
counts towards no quorum (thesis §4.2.1).  When a voter is removed, or stays
down longer than `GRACE_S`, the supervisor replaces it:

1. promote the most caught-up live learner (the voting set grows by one),
2. once that is committed, demote the down voter to a learner -- it keeps
   receiving the log, so if it comes back it is a learner like any other.

One single-server change at a time (thesis §4.1), each waiting for the
previous one to commit (the core refuses otherwise).  Promoting first means
the cluster's fault tolerance never dips during the replacement: with 5
voters and one down, the promotion makes 6 voters (quorum 4) of which 5 are
up; the demotion then leaves 5 voters (quorum 3), all up.

`plan()` is the pure policy (tests/cluster/test_cluster_voters.py);
`VoterKeeper` feeds it what the supervisor sees and carries its decisions
out through the leader's admin port, recording `promote` and `demote`
events in events.csv.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

GRACE_S = 1.0
"""A voter down (its process gone, or silent to the leader) this long is
replaced: about four of the longest election timeouts, so a restart or a
short pause does not churn the membership, while a dead voter is replaced
within a dozen frames."""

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


def plan(view: View, size: int, grace: float = GRACE_S) -> Change | None:
    """The next single-server change that brings the voting set back to
    `size` live voters, or None."""
    if view.pending:
        return None  # thesis §4.1: one change at a time
    down = {n for n, since in view.down_since.items() if n != view.leader}
    long_down = sorted(n for n in view.voters & down if view.now - view.down_since[n] >= grace)
    live_voters = view.voters - down
    live_learners = sorted(view.learners - down - view.joining, key=lambda n: (-view.match.get(n, -1), n))
    if len(live_voters) < size and live_learners and (long_down or len(view.voters) < size):
        learner = live_learners[0]
        why = f"voter {long_down[0]} down for {view.now - view.down_since[long_down[0]]:.1f} s" if long_down \
            else f"{len(view.voters)} voters, {size} wanted"
        return Change("promote", learner, f"learner {learner} promoted to voter ({why}; "
                                          f"match {view.match.get(learner, 0)})")
    if len(view.voters) > size and long_down:
        victim = long_down[0]
        return Change("demote", victim, f"voter {victim} demoted to learner (down for "
                                        f"{view.now - view.down_since[victim]:.1f} s; {len(live_voters)} live voters)")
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
    _asked: tuple[Change, float] | None = None
    _stepped: float | None = None  # when step last looked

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
        return View(frozenset(st["voters"]), frozenset(st.get("learners", ())),
                    {int(k): v for k, v in st.get("progress", {}).items()}, dict(self.down_since), now,
                    st["id"], pending=st.get("config_index", 0) > st.get("commit", 0),
                    joining=frozenset(self.joining))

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
