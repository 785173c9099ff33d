"""`rafting-cluster chaos` (cluster/cli/chaos.py), driven against a
stand-in cluster: a supervisor that carries out verbs as cluster/supervisor/faults.py
and cluster/supervisor/outcome.py do -- including the lag of its view of the leader
behind a kill -- and nodes that answer their own status.

- It keeps a majority of the voters alive, not of the members: with 5
  voters among 30 agents, counting all members let it kill 4 of the 5.
- It does not fail itself on a race it made: it used to name its targets by
  words the supervisor resolved against its own view, which names a leader
  chaos has just killed until its next poll round, and a transfer through
  it failed (seed 3 of the soak: "transfer to 2 refused by the leader: node
  ... unreachable: Connection refused").  A fault the cluster changed under
  is skipped, with the reason; one the cluster refused while nothing had
  changed stays a failure."""

from __future__ import annotations

import random
import time

import pytest

from cluster.cli.chaos import chaos, may_lose_a_voter, minority_of_voters
from cluster.cli.control import Failed

VOTERS = [0, 1, 2, 3, 4]


def not_made(message: str) -> Failed:
    exc = Failed(message)
    exc.made = False  # the supervisor's "made": false -- nothing was done
    return exc


class StandIn:
    """The supervisor's side of the control socket, as far as chaos uses it,
    and every node's own status.  After a kill of the leader the
    supervisor goes on naming it for `lag_s` (its poll round), as
    cluster/supervisor/watch.py does."""

    def __init__(self, agents: int, voters: list[int], lag_s: float = 0.0) -> None:
        self.nodes = list(range(agents))
        self.voters = voters
        self.down: set[int] = set()
        self.paused: set[int] = set()
        self.leader: int | None = voters[0]  # who really leads
        self.seen_leader: int | None = self.leader  # ... and whom the supervisor names
        self.seen_at = 0.0  # when the supervisor will have seen it
        self.lag_s = lag_s
        self.most_voters_out = 0
        self.groups: list[list[int]] = []
        self.through_dead_leader = 0  # requests the supervisor sent to a leader already gone
        self.refuse_transfers: str | None = None
        self.on_transfer = None

    # --- what the supervisor answers --------------------------------------------------------

    def supervisors_leader(self) -> int | None:
        return self.seen_leader if time.monotonic() < self.seen_at else self.leader

    def control(self, run, request: dict, timeout: float = 60.0) -> dict:
        verb, target = request["verb"], request.get("node")
        if verb == "info":
            return {"leader": self.supervisors_leader(), "voters": self.voters,
                    "nodes": {str(n): {"left": False, "running": n not in self.down, "paused": n in self.paused}
                              for n in self.nodes}}
        if verb == "partition":
            self.groups.append(request["group"])
            return {"done": "partitioned"}
        if verb in ("heal", "isolate"):  # (chaos heals a cut before any other fault)
            return {"done": verb}
        node = self.resolve(target)
        if verb == "transfer":
            return self.transfer(node)
        if verb in ("kill", "pause"):
            if node in self.down:
                raise not_made(f"node {node} is not running")
            (self.paused if verb == "pause" else self.down).add(node)
        elif verb == "restart":
            if node not in self.down:
                raise not_made(f"node {node} is running; kill it first")
            self.down.discard(node)
        else:  # resume
            self.paused.discard(node)
        voters_up = [v for v in self.voters if v not in self.down | self.paused]
        self.most_voters_out = max(self.most_voters_out, len(self.voters) - len(voters_up))
        if self.leader in self.down | self.paused or self.leader is None:
            if self.leader is not None:  # the supervisor sees it gone only at its next poll round
                self.seen_leader, self.seen_at = self.leader, time.monotonic() + self.lag_s
            self.leader = voters_up[0] if len(voters_up) > len(self.voters) // 2 else None
        return {"done": f"{verb} {node}", "node": node}

    def transfer(self, node: int) -> dict:
        leader = self.supervisors_leader()  # the supervisor asks whom it takes for the leader
        if leader is None or leader == node:
            raise not_made(f"cannot transfer to {node}: leader is {leader}")
        if leader in self.down:
            self.through_dead_leader += 1
            raise not_made(f"transfer to {node} refused by the leader: node at 127.0.0.1:{4321 + leader} "
                           f"unreachable: [Errno 111] Connection refused")
        if self.on_transfer is not None:
            self.on_transfer(self, node)
        if self.leader != leader:
            raise not_made(f"transfer to {node} refused by the leader: not the leader (leader: {self.leader})")
        if self.refuse_transfers:
            raise not_made(f"transfer to {node} refused by the leader: {self.refuse_transfers}")
        self.leader = self.seen_leader = node
        return {"done": f"leadership moved to {node}", "node": node}

    def resolve(self, target) -> int:  # cluster/supervisor/faults.py resolve, against the supervisor's view
        leader = self.supervisors_leader()
        live = [n for n in self.nodes if n not in self.down | self.paused]
        if target == "leader":
            return leader
        if target == "follower":
            return min(n for n in live if n != leader)
        if target == "next":
            voters = sorted(set(self.voters) & set(live) | {leader})
            return voters[(voters.index(leader) + 1) % len(voters)]
        return target

    # --- cluster/cli/chaos.py's Cluster -----------------------------------------------------

    def gone(self) -> str | None:
        return None

    def info(self) -> dict:
        return self.control(None, {"verb": "info"})

    def act(self, request: dict) -> dict:
        return self.control(None, request)

    def own(self, ids: list[int]) -> dict[int, dict]:
        def row(n: int) -> dict:
            if n in self.down:
                return {"id": n, "age_ms": None, "why": "connection refused"}
            if n in self.paused:
                return {"id": n, "age_ms": None, "why": "stopped (SIGSTOP): no answer within 0.5 s"}
            return {"id": n, "age_ms": 1, "role": "leader" if n == self.leader else "follower", "term": 2,
                    "voters": self.voters}
        return {n: row(n) for n in ids}


def run_chaos(stand_in: StandIn, netns: bool = False, seed: int = 7, duration: float = 0.4) -> tuple[int, str]:
    lines: list[str] = []
    code = chaos(stand_in, seed, duration, 2000.0, netns, say=lines.append)
    return code, "\n".join(lines)


@pytest.mark.parametrize("netns", [False, True])
def test_chaos_keeps_a_majority_of_the_voters_alive_not_of_the_members(netns):
    stand_in = StandIn(30, VOTERS)
    code, out = run_chaos(stand_in, netns)
    assert code == 0 and "fault(s) injected, 0 did not happen" in out
    assert stand_in.most_voters_out == 2  # it did go as far as a majority allows, and no further
    if netns:  # --netns: real partitions too, each cutting off a minority of the voters
        assert stand_in.groups and all(1 <= len(set(g) & set(VOTERS)) <= 2 for g in stand_in.groups)


def test_chaos_does_not_fail_itself_on_a_leader_it_has_just_killed():
    stand_in = StandIn(5, VOTERS, lag_s=0.02)  # the supervisor's poll round, on a busy machine
    code, out = run_chaos(stand_in, seed=3)
    assert code == 0, out
    assert "fault(s) injected, 0 did not happen" in out
    assert "FAILED" not in out and stand_in.through_dead_leader == 0
    # It did meet the race: a round that came while the supervisor still named a dead leader.
    assert any(line.startswith("chaos: transfer skipped: node ") and line.endswith(" is not running")
               for line in out.splitlines())


def test_a_fault_the_cluster_changed_under_is_skipped_with_the_reason():
    stand_in = StandIn(5, VOTERS)

    def election(s: StandIn, target: int) -> None:  # between chaos's look and the transfer, another wins
        s.leader = s.seen_leader = next(v for v in s.voters if v not in (s.leader, target) and v not in s.down)
        s.on_transfer = None

    stand_in.on_transfer = election
    code, out = run_chaos(stand_in, seed=1)
    assert code == 0, out
    line = next(line for line in out.splitlines() if "changed under it" in line)
    assert line.startswith("chaos: transfer skipped: the cluster changed under it: node ")
    assert "is not the leader any more" in line and "refused by the leader: not the leader" in line
    assert ", 1 skipped: the cluster changed under them" in out


def test_a_fault_the_cluster_refused_for_a_reason_of_its_own_stays_a_failure():
    stand_in = StandIn(5, VOTERS)
    stand_in.refuse_transfers = "RuntimeError: the disk is on fire"  # nothing changed: its premises hold
    code, out = run_chaos(stand_in, seed=1)
    assert code == 1
    assert "chaos: transfer FAILED: transfer to" in out and "the disk is on fire" in out
    assert "changed under it" not in out


def test_without_learners_chaos_still_takes_a_minority_down():
    assert may_lose_a_voter(VOTERS, [])
    assert may_lose_a_voter(VOTERS, [1])
    assert not may_lose_a_voter(VOTERS, [1, 2])
    assert not may_lose_a_voter(VOTERS, [1, 2, 29, 28])
    assert may_lose_a_voter(VOTERS, [27, 28, 29])  # learners down cost no voter


def test_a_partition_cuts_off_a_minority_of_the_voters_however_many_learners_go_with_it():
    rng = random.Random(1)
    live = list(range(30))
    for _ in range(200):
        group = minority_of_voters(rng, VOTERS, live)
        assert 1 <= len(set(group) & set(VOTERS)) <= 2
        assert len(group) == len(set(group)) and set(group) <= set(live)
    assert minority_of_voters(random.Random(1), [0, 1, 2], [0, 1, 2]) in ([0], [1], [2])
