"""End to end (issue 19): each dynamics model and shape over real processes.

Every node holds bit-identical state for every model -- the same digest at
every index on every node, across a follower's and the leader's SIGKILL and
restart -- and the positions every node wrote equal the model's in-process
reference exactly. A user's law from a module outside the project drives a
swarm; a follower restarted with a changed copy of that module stops with
the fingerprint message, and the others keep framing."""

from __future__ import annotations

import signal
import textwrap

import pytest

from tests.e2e.test_e2e_agent import assert_contiguous, assert_logs_agree, assert_matches_reference, frames_of

FAST = {"dt": 0.05}


def at_frame(c, frame, ids=None):
    def done():
        st = c.statuses(ids)
        want = len(c.ids if ids is None else list(ids))
        return len(st) == want and all(s["frame"] >= frame for s in st.values())
    return done


@pytest.mark.parametrize("dynamics,shape", [("single", "wedge"), ("double", "line"), ("unicycle", "grid")])
def test_every_node_holds_the_same_state_for_each_model_across_kills_and_restarts(cluster, dynamics, shape):
    c = cluster(3, cluster={"frames": 90}, formation=FAST | {"dynamics": dynamics, "shape": shape})
    c.start()
    leader = c.wait_leader()
    follower = next(i for i in c.ids if i != leader)
    c.wait_until(at_frame(c, 15, [leader]), "frame 15", timeout=60)
    c.kill(follower, signal.SIGKILL)
    assert c.wait_exit(follower) == -signal.SIGKILL
    c.wait_until(at_frame(c, 30, [leader]), "frame 30 without the follower", timeout=60)
    c.start_node(follower)
    c.wait_until(at_frame(c, 40), "the follower back and caught up", timeout=60)
    c.kill(leader, signal.SIGKILL)
    assert c.wait_exit(leader) == -signal.SIGKILL
    survivors = [i for i in c.ids if i != leader]
    c.wait_leader(survivors, exclude=[leader], timeout=40)
    c.wait_until(at_frame(c, 60, survivors), "frame 60 under the new leader", timeout=60)
    c.start_node(leader)

    def all_done():
        st = c.statuses()
        return len(st) == 3 and all(s["frame"] == 90 for s in st.values()) \
            and len({s["applied"] for s in st.values()}) == 1
    c.wait_until(all_done, "every node at frame 90 with the same entries applied", timeout=60)
    assert c.stop() == []

    union = assert_logs_agree(c, c.ids)  # the same digest at every index on every node
    assert {kind for _, kind, _ in union.values()} >= {"init", "step"}
    for n in c.ids:
        order, positions = frames_of(c, n)
        assert_contiguous(order, n)
        assert_matches_reference(c, positions)  # each frame exactly the model's reference


LAW = """
def law(x, goals, k, **_):
    return k * (goals - x)
"""


def test_a_follower_with_a_changed_copy_of_the_law_stops_and_the_others_frame_on(cluster, tmp_path, monkeypatch):
    lawdir = tmp_path / "laws"
    lawdir.mkdir()
    module = lawdir / "outside_law.py"
    module.write_text(textwrap.dedent(LAW))
    monkeypatch.setenv("PYTHONPATH", f"{lawdir}:{__import__('os').environ.get('PYTHONPATH', '')}")
    c = cluster(3, formation=FAST | {"law": "outside_law:law"})
    c.start()
    leader = c.wait_leader()
    c.wait_until(at_frame(c, 120), "the user's law to drive every node to frame 120", timeout=60)
    assert max(abs(float(r["error"])) for r in c.rows(leader, "positions.csv")[-3:]) < 0.05  # converged

    follower = next(i for i in c.ids if i != leader)
    c.kill(follower, signal.SIGKILL)
    c.wait_exit(follower)
    module.write_text(module.read_text() + "\n# edited on one host only\n")
    c.start_node(follower)
    assert c.wait_exit(follower, timeout=40) == 6  # EXIT_LAW_MISMATCH
    text = c.log_text(follower)
    assert "law outside_law:law" in text and "the swarm runs fingerprint" in text and "this node's copy has" in text
    assert "Traceback" not in text
    stop = c.rows(follower, "events.csv")[-1]
    assert stop["type"] == "stop" and "law mismatch" in stop["detail"]

    others = [i for i in c.ids if i != follower]
    now = max(s["frame"] for s in c.statuses(others).values())
    c.wait_until(at_frame(c, now + 20, others), "the others to frame on", timeout=60)
    assert c.stop() == []
    assert_logs_agree(c, c.ids)  # the stopped node wrote no row for what it refused


def test_a_reshape_is_replicated_to_every_node_and_a_shape_it_cannot_take_is_refused(cluster):
    from rafting.formation import FormationSettings, shapes

    c = cluster(3, formation=FAST)
    c.start()
    leader = c.wait_leader()
    c.wait_until(at_frame(c, 5), "frame 5", timeout=60)
    bad = c.request(leader, {"op": "reshape", "shape": "points", "points": [[0, 0], [1, 1]]}, timeout=10)
    assert "give at least 3" in bad["error"]
    answer = c.request(leader, {"op": "reshape", "shape": "line", "spacing": 0.5, "wait": True}, timeout=10)
    assert answer.get("ok") and "now a line" in answer["done"], answer
    again = c.request(leader, {"op": "reshape", "shape": "line", "spacing": 0.5}, timeout=10)
    assert again.get("unchanged")
    now = c.status(leader)["frame"]
    c.wait_until(at_frame(c, now + 5), "frames after the reshape", timeout=60)
    assert c.stop() == []
    line = shapes.goals(FormationSettings(shape="line", spacing=0.5), 3).tolist()
    for n in c.ids:
        rows = c.rows(n, "positions.csv")
        last = max(int(r["frame"]) for r in rows)
        goals = [[float(r["goal_x"]), float(r["goal_y"])] for r in rows if int(r["frame"]) == last]
        assert goals == line, f"node {n}"
        kinds = [r["kind"] for r in c.rows(n, "applied.csv")]
        assert kinds.count("reshape") == 1
    assert_logs_agree(c, c.ids)


@pytest.mark.timeout(240)
def test_rafting_cluster_reshape_tells_the_truth_in_its_exit_code(tmp_path):
    from tests.e2e.test_e2e_cluster import Up, leader_of
    from cluster.testbed.processes import cli, wait_for

    with Up(tmp_path, 3, "--dt", "0.05") as up:
        wait_for(lambda: (l := leader_of(up.run)) and l["frame"] >= 5, "frame 5", timeout=60)
        done = cli("reshape", "--shape", "wedge", "--spacing", "0.5", "--run-dir", up.run)
        assert "the formation is now a wedge" in done.stdout
        refused = cli("reshape", "--shape", "points", "--points", "0,0", "--run-dir", up.run, check=False)
        assert refused.returncode != 0 and "give at least 3" in refused.stderr + refused.stdout
        bad = cli("reshape", "--shape", "hexagon", "--run-dir", up.run, check=False)
        assert bad.returncode != 0 and "shape must be one of" in bad.stderr + bad.stdout
        wait_for(lambda: (l := leader_of(up.run)) and l["max_error"] is not None and l["max_error"] < 0.02,
                 "the wedge", timeout=60)
    rows = list(__import__("rafting.records", fromlist=["read_rows"]).read_rows(up.run / "events.csv"))
    assert [r["detail"] for r in rows if r["type"] == "reshape"] == [
        "reshape shape=wedge spacing=0.5: the formation is now a wedge"]
    verdicts = cli("check", "--run-dir", up.run, check=False).stdout
    assert "final formation at frame" in verdicts and "a wedge of 3 agents" in verdicts


def test_a_law_that_raises_holds_the_swarm_with_an_error_row_and_crashes_no_process(cluster, tmp_path, monkeypatch):
    lawdir = tmp_path / "laws"
    lawdir.mkdir()
    (lawdir / "raising_law.py").write_text("def law(x, goals, k, **_):\n    raise ValueError('no input today')\n")
    monkeypatch.setenv("PYTHONPATH", f"{lawdir}:{__import__('os').environ.get('PYTHONPATH', '')}")
    c = cluster(3, formation=FAST | {"law": "raising_law:law"})
    c.start()
    leader = c.wait_leader()

    def error_row():
        return [r for r in c.rows(leader, "events.csv") if r["type"] == "law error"]
    c.wait_until(error_row, "a law error row on the leader", timeout=60)
    row = error_row()[0]
    assert row["detail"] == "law raising_law:law computing frame 1 raised ValueError: no input today"
    assert all(s["frame"] == 0 for s in c.statuses().values())  # the swarm holds at frame 0
    assert all(c.running(i) for i in c.ids)
    assert len(error_row()) == 1  # once per frame it holds at, not once per period
    assert c.stop() == []
    assert "Traceback" not in c.log_text(leader)
