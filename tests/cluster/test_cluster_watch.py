"""What the supervisor watches, and how often (cluster/supervisor/watch.py): the leader
about once a frame and faster just before a scheduled action, the others in
turn, one request in flight per node (a slow answer is waited for, not
re-dialled), an exit the zygote reports noticed without polling, and the
VoterKeeper re-planning a few times a second at most."""

from __future__ import annotations

import asyncio
import threading

import pytest

from cluster.supervisor import watch
from cluster.actions import Action
from cluster.supervisor.supervisor import NodeProc
from cluster.supervisor.voters import VoterKeeper
from cluster.supervisor.zygote import Zygote
from cluster.testbed.processes import wait_for
from tests.cluster.synthetic import Process, supervisor_of




@pytest.fixture
def sup(tmp_path):
    s = supervisor_of(tmp_path / "run")
    yield s
    s.events.close()


class SlowClient:
    """An AdminClient whose answer comes when the test says so."""

    def __init__(self, answer: dict) -> None:
        self.answer, self.requests, self.closed = answer, 0, False
        self.release = asyncio.Event()

    async def request(self, request: dict) -> dict:
        self.requests += 1
        await self.release.wait()
        return self.answer

    async def close(self) -> None:
        self.closed = True


def test_the_leader_is_polled_once_a_frame_and_every_poll_soon_before_an_action_or_the_end(sup):
    sup.frames, sup.frame = 100, 40
    sup.schedule = [Action.from_dict({"frame": 50, "do": "kill", "node": 1}, "test")]
    assert sup._poll_period() == watch.POLL_S == sup.settings.formation.dt
    sup.frame = 50 - watch.SOON_FRAMES
    assert sup._poll_period() == watch.POLL_SOON_S  # the kill happens at its frame, not a poll later
    sup.schedule, sup.frame = [], 97
    assert sup._poll_period() == watch.POLL_S
    sup.frame = 98
    assert sup._poll_period() == watch.POLL_SOON_S  # the run ends at its last frame


def test_the_others_are_asked_in_turn_each_every_poll_others_s(sup):
    others = [NodeProc(n) for n in range(100)]
    asked: list[int] = []
    now = 1000.0
    for _ in range(int(watch.POLL_OTHERS_S / watch.POLL_S) + 1):  # one round more: the first counts no time
        asked += [n.id for n in sup._others_in_turn(others, now)]
        now += watch.POLL_S
    assert sorted(asked) == list(range(100))  # each once in POLL_OTHERS_S, in turn
    assert asked == sorted(asked)


def test_a_slow_answer_is_waited_for_on_the_same_connection_not_redialled(sup, monkeypatch):
    """A busy leader that misses ANSWER_S is taken for silent (no leader
    known), but its request stays in flight: no second request on the
    connection, no new dial; when the answer comes, it leads again."""
    monkeypatch.setattr(watch, "ANSWER_S", 0.05)

    async def scenario():
        leader = NodeProc(0, Process(), status={"role": "leader", "id": 0, "term": 2, "frame": 7})
        leader.client = client = SlowClient({"role": "leader", "id": 0, "term": 2, "frame": 9})
        sup.nodes, sup.leader = {0: leader}, 0
        await sup._poll()
        assert sup.leader is None and leader.status == {}  # silent for now
        await sup._poll()
        assert client.requests == 1 and not client.closed and leader.client is client
        client.release.set()
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        await sup._poll()  # the answer arrived; this round asks again
        assert (sup.leader, sup.frame) == (0, 9)
        assert client.requests == 2 and not client.closed
        client.release.set()
        for task in list(sup._tasks):
            task.cancel()

    asyncio.run(scenario())


def test_an_exit_the_zygote_reports_wakes_the_loop_without_polling(sup, monkeypatch, tmp_path):
    """With no poll rounds and a tick of ten minutes, the main loop still
    records a node's exit at once: the zygote's reader thread wakes it."""
    monkeypatch.setattr("cluster.supervisor.supervisor.TICK_S", 600.0)
    recorded = []
    monkeypatch.setattr(sup, "_record", lambda kind, node, detail="": recorded.append((kind, node, detail)))

    async def no_polls():
        await asyncio.Event().wait()

    sup._poller = no_polls

    async def scenario():
        sup._loop = asyncio.get_running_loop()
        zygote = Zygote(tmp_path, on_exit=sup._exit_reported)
        try:
            main = asyncio.ensure_future(sup._main_loop())
            await asyncio.sleep(0.2)  # the loop is asleep now, until something wakes it
            proc = zygote.spawn(["--id", "0", "--no-such-option"], tmp_path / "node.log")  # exits at once
            sup.nodes = {0: NodeProc(0, proc)}
            for _ in range(600):
                if recorded:
                    break
                await asyncio.sleep(0.05)
            sup._stop()
            await asyncio.wait_for(main, 5)
            for task in list(sup._tasks):
                task.cancel()
        finally:
            zygote.close()

    asyncio.run(scenario())
    assert recorded == [("exit", 0, "exit status 2")]


def test_the_zygote_knows_an_exit_without_being_asked(tmp_path):
    """The reader thread records each exit as the zygote reports it and calls
    back; poll() afterwards is a lookup of what it recorded."""
    told = threading.Event()
    zygote = Zygote(tmp_path, on_exit=told.set)
    try:
        proc = zygote.spawn(["--id", "0", "--no-such-option"], tmp_path / "node.log")
        assert told.wait(20)
        assert zygote._exits[proc.pid] == 2 and proc.poll() == 2
    finally:
        zygote.close()
    assert wait_for(lambda: zygote._gone, "the reader to see the zygote's end")


def test_the_keeper_looks_at_the_membership_at_most_every_step_s(monkeypatch):
    keeper = VoterKeeper(5)
    views = []
    monkeypatch.setattr(keeper, "view", lambda sup: views.append(1))
    clock = [100.0]
    monkeypatch.setattr("cluster.supervisor.voters.time.monotonic", lambda: clock[0])
    for _ in range(10):  # fifty rounds a second
        keeper.step(None)
        clock[0] += 0.02
    assert len(views) == 1
    clock[0] += keeper.every
    keeper.step(None)
    assert len(views) == 2


def test_every_running_node_gives_its_last_word_and_a_silent_one_keeps_its_status(sup, monkeypatch):
    async def fake(addr, cluster_id, token, request, timeout):
        if addr[1] == sup.addresses.address(1)[1]:
            raise OSError("refused")
        return {"id": addr[1], "role": "follower"}

    monkeypatch.setattr(watch, "admin_request", fake)
    gone = Process()
    gone.returncode = 0
    sup.nodes = {0: NodeProc(0, Process()), 1: NodeProc(1, Process(), status={"old": True}),
                 2: NodeProc(2, gone, status={"older": True})}
    asyncio.run(sup._last_words())
    assert sup.nodes[0].status["role"] == "follower"
    assert sup.nodes[1].status == {"old": True} and sup.nodes[2].status == {"older": True}


def test_a_kill_from_outside_is_recorded_as_a_fault_and_one_the_supervisor_made_is_not(sup, monkeypatch):
    """Issue 17 item 10: after `kill -9` from a shell the supervisor logged
    the exit, yet summary.json had no failover and the figures no x: the
    fault rows (`simulate failure`) were only the supervisor's own."""
    recorded = []
    monkeypatch.setattr(sup, "_record", lambda kind, node, detail="": recorded.append((kind, node, detail)))
    killed, ours, crashed = Process(), Process(), Process()
    killed.returncode = ours.returncode = -9
    crashed.returncode = 4
    sup.nodes = {0: NodeProc(0, killed), 1: NodeProc(1, ours, signalled=True), 2: NodeProc(2, crashed)}
    sup._notice_exits()
    assert recorded == [("simulate failure", 0, "killed by SIGKILL, not by the supervisor"),
                        ("exit", 0, "killed by SIGKILL"),
                        ("exit", 1, "killed by SIGKILL"),
                        ("exit", 2, "exit status 4")]
    assert sup.last_killed == 0


def test_the_exit_row_of_a_node_a_full_disk_stopped_says_why(sup, monkeypatch):
    """Issue 16 item 6: the supervisor's `exit` row carries what the node
    left in its status.json -- a row on the run's own disk, which may have
    room when the node's had none."""
    import json

    recorded = []
    monkeypatch.setattr(sup, "_record", lambda kind, node, detail="": recorded.append((kind, node, detail)))
    proc = Process()
    proc.pid, proc.returncode = 4242, 4
    (sup.run_dir.node_dir(1) / "pid").write_text("4242\n")
    (sup.run_dir.node_dir(1) / "status.json").write_text(
        json.dumps({"pid": 4242, "stopped": "disk full: No space left on device"}))
    sup.nodes = {1: NodeProc(1, proc)}
    sup._notice_exits()
    assert recorded == [("exit", 1, "exit status 4: disk full: No space left on device")]


def test_a_leader_whose_process_ended_is_no_longer_the_leader_before_the_next_poll(sup, monkeypatch):
    """The supervisor kept naming a dead leader until its next poll round, so
    `transfer` (or chaos) right after `kill leader` went through the dead
    node ('refused by the leader: ... Connection refused')."""
    from cluster.actions import ActionError

    monkeypatch.setattr(sup, "_record", lambda *args: None)
    gone = Process(-9)
    sup.nodes = {0: NodeProc(0, gone, status={"role": "leader", "id": 0, "term": 2}), 1: NodeProc(1, Process())}
    sup.leader, sup.last_leader = 0, 0
    sup._notice_exits()
    assert sup.leader is None and sup.last_leader == 0
    with pytest.raises(ActionError, match="no leader"):
        sup.resolve("leader")


@pytest.mark.parametrize("leader", [None, 3, 0])
def test_a_transfer_to_a_paused_node_is_refused_as_paused_whoever_leads(sup, monkeypatch, leader):
    """CI failed on the README's `transfer 3  # refused, exit 1: node 3 is
    paused` when node 3 had led: pausing it left no leader known yet, and the
    refusal said 'leader is None' instead of the reason the user acted on."""
    from cluster.actions import ActionError

    monkeypatch.setattr(sup, "_record", lambda *args: None)
    sup.nodes = {n: NodeProc(n, Process(), paused=n == 3) for n in range(5)}
    sup.leader = leader
    with pytest.raises(ActionError, match=r"cannot transfer to 3: it is paused \(SIGSTOP\); resume it first"):
        sup.perform(Action.from_dict({"do": "transfer", "node": 3}, "test"))


def test_a_transfer_while_no_leader_is_known_says_so_and_to_try_again(sup, monkeypatch):
    from cluster.actions import ActionError

    monkeypatch.setattr(sup, "_record", lambda *args: None)
    sup.nodes = {n: NodeProc(n, Process()) for n in range(5)}
    sup.leader = None
    with pytest.raises(ActionError, match="no leader is known right now .*try again"):
        sup.perform(Action.from_dict({"do": "transfer", "node": 3}, "test"))
    sup.leader = 3
    with pytest.raises(ActionError, match="it leads already"):
        sup.perform(Action.from_dict({"do": "transfer", "node": 3}, "test"))
