"""The supervisor's side of the links (cluster/supervisor/links.py, issue 21):
a `links` action changes the table in force, is recorded once, reaches every
running node whole and again any node that does not hold it; an action may
be due at a time instead of a frame (a swarm frozen out of range has no
frames to wait for)."""

from __future__ import annotations

import asyncio
import time

import pytest

from cluster.actions import Action, ActionError
from cluster.supervisor.watch import NodeProc
from rafting.net.link_model import LinkSettings
from rafting.records import read_rows
from rafting.settings import build
from tests.cluster.synthetic import Process, supervisor_of


@pytest.fixture
def sup(tmp_path):
    s = supervisor_of(tmp_path / "run")
    yield s
    s.events.close()


def test_a_links_action_reads_back_from_its_own_dict():
    for action in (Action.from_dict({"do": "links", "frame": 4, "delay_ms": 50, "pair": [0, 3]}),
                   Action.from_dict({"do": "links", "at_s": 20, "range": 1.5})):
        assert Action.from_dict(action.to_dict()) == action
    assert Action.from_dict({"do": "links", "at_s": 20, "range": 1.5}).describe() == "links range 1.5 at 20 s"
    with pytest.raises(ActionError, match="a pair of two different nodes"):
        Action.from_dict({"do": "links", "frame": 1, "loss": 0.5, "pair": [2, 2]})


def test_an_action_due_at_a_time_runs_while_the_frame_stands_still(sup):
    done = []
    sup.perform = lambda action: done.append(action.describe()) or {}
    sup.timed = [Action.from_dict({"do": "links", "at_s": 5.0, "range": 2.0})]
    sup.schedule = [Action.from_dict({"do": "links", "frame": 3, "loss": 0.0})]
    sup.frame, sup.started = 0, time.monotonic()
    sup._run_schedule()
    assert done == []  # neither its frame nor its time has come
    sup.started -= 6.0
    sup._run_schedule()
    assert done == ["links range 2 at 5 s"] and sup.schedule  # the frame's action still waits for frame 3
    sup.frame = 3
    sup._run_schedule()
    assert done == ["links range 2 at 5 s", "links loss 0 at frame 3"]


def test_a_links_change_is_recorded_once_and_handed_whole_to_every_running_node(sup):
    told: dict[int, list[dict]] = {0: [], 1: [], 2: []}

    async def admin(node_id: int, request: dict) -> dict:
        told[node_id].append(request)
        table = build(LinkSettings, request["links"], "test")
        return {"ok": True, "links": table.to_table()} if node_id != 2 or len(told[2]) > 1 else {"error": "busy"}

    async def go():
        sup._admin = admin
        for i in range(3):
            sup.nodes[i] = NodeProc(i, proc=Process(), links=sup.settings.links)
        answer = sup.perform(Action.from_dict({"do": "links", "delay_ms": 30, "pair": [0, 1], "frame": 1}))
        assert "delay_ms 30 for pair 0,1" in answer["done"]
        for _ in range(100):
            await asyncio.sleep(0.01)
            sup.nodes[2].links_retry_at = 0.0  # (no waiting out the retry in a unit test)
            sup._keep_links()
            if not sup.links_owed():
                break
    asyncio.run(go())
    assert sup.links.link(0, 1).delay_ms == 30 and sup.links.link(0, 2).delay_ms == 0
    assert all(node.links == sup.links for node in sup.nodes.values())
    assert [len(told[i]) for i in range(3)] == [1, 1, 2]  # node 2 refused once and was asked again
    assert told[0][0]["links"]["pair"] == [{"a": 0, "b": 1, "delay_ms": 30.0}]
    epochs = [r["epoch"] for rs in told.values() for r in rs]
    assert len(set(epochs)) == len(epochs)  # numbered: a node applies none older than one it applied
    sup.events.close()
    rows = [r for r in read_rows(sup.run_dir.events_file) if r["type"] == "links"]
    assert len(rows) == 1 and rows[0]["node"] == "" and rows[0]["detail"].startswith("delay_ms 30 for pair 0,1")


def test_a_bad_links_request_is_refused_and_leaves_the_table_as_it_was(sup):
    before = sup.links
    with pytest.raises(ActionError, match="loss must be a probability"):
        sup._control({"verb": "links", "loss": 3.0})  # what `rafting-cluster links --loss 3` sends
    with pytest.raises(ActionError, match="links needs some of"):
        sup._control({"verb": "links", "pair": [0, 1]})
    assert sup.links == before


def test_the_verb_says_done_only_once_every_running_node_holds_the_links_and_names_a_paused_one(sup):
    from cluster.supervisor import outcome

    async def admin(node_id: int, request: dict) -> dict:
        return {"ok": True, "links": request["links"]}

    async def go(paused: bool) -> dict:
        sup._admin = admin
        for i in range(3):
            sup.nodes[i] = NodeProc(i, proc=Process(), links=sup.settings.links, paused=paused and i == 2)
        action = Action.from_dict({"do": "links", "loss": 0.2})
        return await outcome.outcome(sup, action, sup.perform(action))
    assert asyncio.run(go(False))["done"].endswith("held by every node that runs")
    with pytest.raises(ActionError, match=r"not held yet by node 2 \(paused \(SIGSTOP\): told when it resumes\)"):
        asyncio.run(go(True))
