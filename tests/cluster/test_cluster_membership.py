"""Joins and leaves tell the truth (cluster/supervisor/membership.py).  A node that
leaves is stopped only once a configuration without it is committed: a
leader cut off from its majority appends the removal and answers at once,
and the supervisor used to stop the node on that answer and say it had
left, while the survivors' configuration still listed it as a voter.  A
node that joins is promoted only once it has caught up: it used to be
promoted after a 20 s wait whether or not it had."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import pytest

from cluster.supervisor import membership

from cluster.supervisor import outcome
from cluster.actions import Action
from cluster.supervisor.faults import Faults
from cluster.supervisor.membership import Membership
from cluster.supervisor.voters import VoterKeeper
from cluster.supervisor.watch import NodeProc

pytestmark = pytest.mark.timeout(30)


class StandInSupervisor(Membership):
    """The supervisor as far as a leave goes: its nodes' latest statuses and
    the leader's admin port, played by `answer`."""

    leave_commit_s = 0.6

    def __init__(self, tmp_path, proc) -> None:
        self.nodes = {n: NodeProc(n, member_since=1) for n in range(3)}  # founders
        self.nodes[0].proc = proc
        self.leader, self.term, self.frame = 0, 3, 40
        self.errors: list[str] = []
        self.asked: list[dict] = []
        self.recorded: list[tuple] = []
        self.keeper, self.network = VoterKeeper(3), None
        self.run_dir = type("RunDir", (), {"node_dir": lambda _, n: tmp_path / str(n)})()
        (tmp_path / "0").mkdir()
        self.status_all(voters=[0, 1, 2], config_index=6, commit=5)  # the removal appended, not committed

    def status_all(self, **status) -> None:
        for node in self.nodes.values():
            node.status = {"learners": []} | status

    async def _admin(self, node_id: int, request: dict) -> dict:
        self.asked.append({"to": node_id} | request)
        return {"index": 6 if request["op"] == "remove" else 5}

    def _record(self, kind, node, detail="") -> None:
        self.recorded.append((kind, node, detail))


@pytest.fixture
def node_process():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_a_removal_appended_but_not_committed_fails_the_leave_and_leaves_the_node_running(tmp_path, node_process):
    sup = StandInSupervisor(tmp_path, node_process)
    error = asyncio.run(sup._leave(0))
    assert error is not None and "not committed" in error and "keeps running" in error
    assert "leader 0 in term 3 at index 6" in error
    assert node_process.poll() is None and not sup.nodes[0].stopped and not sup.nodes[0].left
    assert not (tmp_path / "0" / "left").exists()
    assert [a["op"] for a in sup.asked] == ["leave_formation", "remove"]  # asked once per leader and term


def test_a_new_leader_is_asked_again_and_its_committed_removal_stops_the_node(tmp_path, node_process):
    sup = StandInSupervisor(tmp_path, node_process)
    sup.leave_commit_s = 10.0

    async def go():
        leave = asyncio.ensure_future(sup._leave(0))
        await asyncio.sleep(0.2)
        assert node_process.poll() is None  # appended only: nothing is stopped
        sup.leader, sup.term = 1, 4  # the old leader was cut off; 1 leads without the removal in its log
        await asyncio.sleep(0.2)
        sup.status_all(voters=[1, 2], config_index=8, commit=8)  # 1's removal of 0 is committed
        return await leave

    assert asyncio.run(go()) is None
    assert [(a["op"], a["to"]) for a in sup.asked] == [("leave_formation", 0), ("remove", 0), ("remove", 1)]
    assert node_process.wait(5) != 0 and sup.nodes[0].left and (tmp_path / "0" / "left").exists()


def test_a_status_from_before_a_node_joined_is_no_proof_of_its_removal(tmp_path, node_process):
    sup = StandInSupervisor(tmp_path, node_process)
    sup.nodes[3] = NodeProc(3, proc=node_process, member_since=7)  # joined: its add_learner entry is index 7
    sup.nodes[0].proc = None
    sup.nodes[1].status = {"voters": [0, 1, 2], "learners": [], "config_index": 1, "commit": 6}  # not polled since
    sup.nodes[2].status = {"voters": [0, 1, 2], "learners": [3], "config_index": 7, "commit": 9}
    error = asyncio.run(sup._leave(3))
    assert error is not None and "not committed" in error
    assert node_process.poll() is None and not sup.nodes[3].left


def test_a_joined_node_that_never_catches_up_is_not_promoted(tmp_path, node_process, monkeypatch):
    monkeypatch.setattr(membership, "JOIN_CATCH_UP_S", 0.5, raising=False)  # (the old code waited 20 s)
    sup = StandInSupervisor(tmp_path, node_process)
    sup.nodes[3] = NodeProc(3)
    sup.nodes[1].proc = sup.nodes[3].proc = node_process  # both up (one process plays them)
    sup.nodes[0].status = {"id": 0, "role": "leader", "voters": [0, 1], "learners": [3], "config_index": 5,
                           "commit": 100, "progress": {"1": 100, "3": 2}}  # 3 is far behind, and stays so
    error = asyncio.run(sup._join(3))
    assert error is not None and "not promoted" in error and "not caught up" in error
    assert "promote" not in [a["op"] for a in sup.asked] and not sup.recorded
    assert sup.nodes[3].member_since == 5  # its add_learner entry, from the leader's answer


def test_a_joined_node_is_promoted_once_it_holds_what_was_committed_a_moment_ago(tmp_path, node_process):
    sup = StandInSupervisor(tmp_path, node_process)
    sup.nodes[3] = NodeProc(3)
    sup.nodes[1].proc = sup.nodes[3].proc = node_process  # both up (one process plays them)
    sup.nodes[0].status = {"id": 0, "role": "leader", "voters": [0, 1], "learners": [3], "config_index": 5,
                           "commit": 100, "progress": {"1": 100, "3": 100}}
    assert asyncio.run(sup._join(3)) is None
    assert [a["op"] for a in sup.asked] == ["join_formation", "add_learner", "promote"]
    assert sup.recorded == [("config", 3, "promoted from learner to voter")]


class JoiningSupervisor(Faults):
    """The supervisor as far as `join --count 2` goes: perform's join branch
    and the outcome, over nodes whose own statuses `own` plays.  The
    leader's status is as polled before the joins: it lists neither."""

    def __init__(self) -> None:
        self.nodes = {n: NodeProc(n, member_since=1) for n in range(3)}
        self.leader = 0
        self.nodes[0].status = {"id": 0, "role": "leader", "voters": [0, 1, 2], "learners": [], "config_index": 1}
        self.keeper = VoterKeeper(0)
        self.own: dict[int, dict] = {}
        self.recorded: list[tuple] = []

    def _start(self, node_id: int, join: bool = False) -> NodeProc:
        self.nodes[node_id] = NodeProc(node_id)
        return self.nodes[node_id]

    def _record(self, kind, node, detail="") -> None:
        self.recorded.append((kind, node, detail))

    def _spawn(self, coro):
        return asyncio.ensure_future(coro)

    async def _join(self, node_id: int) -> str | None:  # both promoted: 3 founders, 5 voters wanted
        index = 4 + 2 * (node_id - 3)  # add_learner 3 at 3, its promotion at 4; 4's at 5 and 6
        self.nodes[node_id].join_config = index
        self.own[node_id] = {"id": node_id, "membership": "voter", "voters": [0, 1, 2, 3, 4][:node_id + 1],
                             "learners": [], "config_index": index}
        return None


def test_join_count_2_says_one_line_per_node_with_the_role_it_really_has(monkeypatch):
    # It printed one line, for the last node only, with its role from the
    # leader's cached status: "node 4 joined the cluster as a learner (the
    # voting set is full)" while both were voters already.
    sup = JoiningSupervisor()

    async def own_status(_, node_id):
        return sup.own.get(node_id)

    monkeypatch.setattr(outcome, "_ask", own_status)
    action = Action("join", count=2)

    async def join():
        return await outcome.outcome(sup, action, sup.perform(action))

    lines = asyncio.run(join())["done"].splitlines()
    assert lines == ["node 3 joined the cluster as a voter, and the formation",
                     "node 4 joined the cluster as a voter, and the formation"]


def test_a_joined_node_is_called_a_learner_only_by_its_own_status(monkeypatch):
    sup = JoiningSupervisor()
    sup.nodes[0].status["voters"] = [0, 1, 2, 3, 4]  # a voter by the leader's (stale) word

    async def own_status(_, node_id):
        return {"membership": "learner", "voters": [0, 1, 2, 3, 4], "learners": [node_id], "config_index": 9}

    monkeypatch.setattr(outcome, "_ask", own_status)
    action = Action("join")

    async def join():
        return await outcome.outcome(sup, action, sup.perform(action))

    assert asyncio.run(join())["done"] == "node 3 joined the cluster as a learner (the voting set is full), " \
                                          "and the formation"
