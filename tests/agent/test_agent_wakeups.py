"""A node wakes when something needs it (issue 8: in a swarm of a hundred
processes on two cores, idle wake-ups are what the learners spend):

- a learner's ticker wakes once a LEARNER_TICK_S and is fed the ticks that
  came due meanwhile; a configuration change that promotes it wakes it at
  once, and from then on it ticks every tick like any voter;
- under leader control a follower's frame pacer has nothing to do, so it
  sleeps until woken (by becoming leader); under agent control it looks
  every half period for its own input to send.

No speed is asserted: only how often the loops ran, with margins that a
loaded machine (fewer turns, never more) cannot break."""

from __future__ import annotations

import asyncio

import pytest

from rafting.agent import node as node_module
from rafting.raft import AppendEntries, ClusterConfig, Entry, EntryKind, Role
from rafting.raft.codec import encode_config_bytes


@pytest.fixture
def open_node(open_agent):
    """open_node(id, *options): an AgentNode of a 3-agent cluster with one voter (node 0), never listening."""
    return lambda node_id, *options: open_agent(node_id, "--agents", "3", "--voters", "1", *options)


def _count_calls(obj, name: str) -> list[int]:
    calls = [0]
    real = getattr(obj, name)

    def counted(*a, **kw):
        calls[0] += 1
        return real(*a, **kw)
    setattr(obj, name, counted)
    return calls


async def _until(condition, limit_s: float) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + limit_s
    while not condition() and loop.time() < end:
        await asyncio.sleep(0.01)
    return condition()


def test_a_learner_wakes_once_a_learner_tick_and_is_fed_the_ticks_due(open_node, monkeypatch):
    monkeypatch.setattr(node_module, "LEARNER_TICK_S", 0.25)
    learner = open_node(2)
    assert not learner.raft.is_voter
    calls = _count_calls(learner, "process")

    async def body():
        loop = asyncio.get_running_loop()
        began = loop.time()
        task = asyncio.create_task(learner.ticker())
        third = await _until(lambda: calls[0] >= 3, 10.0)  # at 0, 0.25 and 0.5 s
        at, elapsed, then = loop.time() - began, learner.raft.election_elapsed, calls[0]
        await asyncio.sleep(0.1)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return third, at, elapsed, calls[0] - then
    third, at, elapsed, more = asyncio.run(body())
    assert third and at >= 0.5
    assert more <= 1  # in the next 0.1 s: a voter's ticker ran ten times in that time
    # Its election timer follows wall time (tick_ms = 10), fed in batches; it
    # only never campaigns.
    assert elapsed >= 45 and learner.raft.role is Role.FOLLOWER


def test_a_learner_promoted_by_an_appended_configuration_ticks_at_once(open_node, monkeypatch):
    monkeypatch.setattr(node_module, "LEARNER_TICK_S", 30.0)
    learner = open_node(2)
    calls = _count_calls(learner, "process")
    promote = ClusterConfig(frozenset({0, 2}), frozenset({1}))

    async def body():
        task = asyncio.create_task(learner.ticker())
        await asyncio.sleep(0.1)
        before = calls[0]
        # The leader appends the configuration that makes us a voter; it takes
        # effect on append (thesis §4.1), and our ticks count from then on.
        learner.raft.step(0, AppendEntries(1, 0, 0, 0, (Entry(1, 1, EntryKind.CONFIG, encode_config_bytes(promote)),),
                                           0))
        learner._schedule()
        ticked = await _until(lambda: calls[0] - before >= 10, 10.0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return before, ticked
    before, ticked = asyncio.run(body())
    assert learner.raft.is_voter
    assert before <= 1 and ticked  # without the wake-up it would sleep its 30 s


def test_a_follower_under_leader_control_has_its_frame_pacer_sleep_until_woken(open_node):
    follower = open_node(2)
    calls = _count_calls(follower.frames, "_process")

    async def body():
        task = asyncio.create_task(follower.frames.run())
        await asyncio.sleep(0.4)
        asleep = calls[0]
        follower.machine.on_frame(3)  # a frame applied: nothing for a follower to do under leader control
        await asyncio.sleep(0.1)
        still = calls[0]
        follower.frames.wake.set()  # what the node does when we become leader
        woken = await _until(lambda: calls[0] > still, 5.0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return asleep, still, woken
    asleep, still, woken = asyncio.run(body())
    assert (asleep, still, woken) == (0, 0, True)


def test_a_follower_under_agent_control_looks_for_its_input_every_half_period(open_node):
    follower = open_node(2, "--control", "agents")
    calls = _count_calls(follower.frames, "_process")

    async def body():
        task = asyncio.create_task(follower.frames.run())
        looked = await _until(lambda: calls[0] >= 3, 10.0)  # every 50 ms (dt = 0.1)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return looked
    assert asyncio.run(body())


def test_the_leaders_frame_pacer_wakes_about_once_a_frame_not_ten_times(open_node):
    """Node 0 is the only voter: it elects itself and commits alone.  Its
    pacer sleeps until the next frame is due or its last frame is applied;
    it used to look ten times a period."""
    leader = open_node(0, "--frames", "0")
    calls = _count_calls(leader.frames, "_process")

    async def body():
        tasks = [asyncio.create_task(leader.ticker()), asyncio.create_task(leader.frames.run())]
        framing = await _until(lambda: leader.machine.swarm.frame >= 2, 10.0)
        first, looked = leader.machine.swarm.frame, calls[0]
        await asyncio.sleep(1.0)
        frames, looks = leader.machine.swarm.frame - first, calls[0] - looked
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        return framing, frames, looks
    framing, frames, looks = asyncio.run(body())
    assert framing and leader.raft.role is Role.LEADER
    assert frames >= 3  # dt = 0.1: about ten in the second, fewer on a loaded machine
    assert looks <= 3 * frames + 2, f"{looks} looks for {frames} frames"
