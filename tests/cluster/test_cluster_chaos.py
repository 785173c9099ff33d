"""`rafting-cluster chaos` keeps a majority of the voters alive -- not of the
members: with 5 voters among 30 agents, counting all members let it kill 4
of the 5 voters (learners count towards no quorum).  Driven here against a
stand-in supervisor that resolves targets as cluster/faults.py does."""

from __future__ import annotations

import argparse
import random
from types import SimpleNamespace

import pytest

from cluster import cli_live
from cluster.cli_control import Failed
from cluster.cli_live import may_lose_a_voter, minority_of_voters

VOTERS = [0, 1, 2, 3, 4]


class StandIn:
    """The supervisor's side of the control socket, as far as chaos uses it."""

    def __init__(self, agents: int, voters: list[int]) -> None:
        self.nodes = list(range(agents))
        self.voters = voters
        self.out: set[int] = set()  # killed or paused
        self.leader: int | None = voters[0]
        self.most_voters_out = 0
        self.groups: list[list[int]] = []

    def control(self, run, request: dict, timeout: float = 60.0) -> dict:
        verb, target = request["verb"], request.get("node")
        if verb == "info":
            return {"leader": self.leader, "voters": self.voters,
                    "nodes": {str(n): {"left": False} for n in self.nodes}}
        if verb == "partition":
            self.groups.append(request["group"])
            return {"done": "partitioned"}
        if verb in ("heal", "isolate"):  # (chaos heals a cut before any other fault)
            return {"done": verb}
        if verb == "transfer":
            return {"done": "transferring"}
        node = self.resolve(target)
        if verb in ("kill", "pause"):
            if node in self.out:
                raise Failed(f"node {node} is not running")
            self.out.add(node)
        else:  # restart, resume
            self.out.discard(node)
        voters_up = [v for v in self.voters if v not in self.out]
        self.most_voters_out = max(self.most_voters_out, len(self.voters) - len(voters_up))
        if self.leader in self.out or self.leader is None:
            self.leader = voters_up[0] if len(voters_up) > len(self.voters) // 2 else None
        return {"done": f"{verb} {node}", "node": node}

    def resolve(self, target) -> int:
        if target == "leader":
            return self.leader
        if target == "follower":  # the lowest-numbered live follower (cluster/faults.py resolve)
            return min(n for n in self.nodes if n != self.leader and n not in self.out)
        return target


@pytest.fixture
def chaos(monkeypatch):
    def run_chaos(stand_in: StandIn, netns: bool = False) -> int:
        run = SimpleNamespace(supervisor_pid=lambda: 1, path="runs/x",
                              settings=lambda: SimpleNamespace(cluster=SimpleNamespace(netns=netns)))
        monkeypatch.setattr(cli_live.RunDir, "open", staticmethod(lambda path: run))
        monkeypatch.setattr(cli_live, "_control", stand_in.control)
        args = argparse.Namespace(run_dir=None, seed=7, duration=0.4, rate=2000.0)
        return cli_live.cmd_chaos(args)
    return run_chaos


@pytest.mark.parametrize("netns", [False, True])
def test_chaos_keeps_a_majority_of_the_voters_alive_not_of_the_members(chaos, capsys, netns):
    stand_in = StandIn(30, VOTERS)
    assert chaos(stand_in, netns) == 0
    assert "fault(s) injected, 0 did not happen" in capsys.readouterr().out
    assert stand_in.most_voters_out == 2  # it did go as far as a majority allows, and no further
    if netns:  # --netns: real partitions too, each cutting off a minority of the voters
        assert stand_in.groups and all(1 <= len(set(g) & set(VOTERS)) <= 2 for g in stand_in.groups)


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
