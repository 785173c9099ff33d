"""The web view of a real cluster (issue 20): `up --web` serves it from the
supervisor; without the token nothing happens; with it the state is the
status rows and the committed positions, the stream follows the frames,
each action has its CLI verb's outcome (done, or refused the way the CLI
refuses it); the page in a headless Chromium shows 5 agents and 5 lanes
and its kill button kills the node; a finished run replays with its slider.

The tests of this module share one cluster (module fixture `web_run`), in
file order: the page first, then the actions (which end with a join and a
leave), then the replay of the finished run.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
import urllib.request

import pytest

from cluster import process
from cluster.ports import free_base_port
from cluster.rundir import alive
from cluster.status import ROW_KEYS
from cluster.testbed.processes import cli, wait_for
from cluster.web.server import VERBS
from tests.web.conftest import HOST, api

pytestmark = pytest.mark.timeout(240)


def rows_by_id(web_run) -> dict[int, dict]:
    status, state = web_run.api("/api/state")
    assert status == 200, state
    return {r["id"]: r for r in state["nodes"]}


def supervisor_rows(web_run) -> list[str]:
    """The supervisor's own events.csv: every fault it makes is a row here."""
    return (web_run.run / "events.csv").read_text().splitlines()


def a_follower(web_run) -> int:
    rows = rows_by_id(web_run)
    return min(n for n, r in rows.items() if r["role"] == "follower" and r["state"] == "running")


def test_up_web_prints_its_tokenized_url_and_writes_it_for_its_owner_only(web_run):
    assert f"web view: {web_run.url}" in web_run.printed
    assert web_run.url.startswith(f"http://127.0.0.1:{web_run.port}/?token=")
    assert stat.S_IMODE(os.stat(web_run.run / "web.url").st_mode) == 0o600


def test_without_the_token_every_action_is_401_and_nothing_happens(web_run):
    wait_for(lambda: all(r["state"] == "running" and r["role"] for r in rows_by_id(web_run).values()),
             "every node answering", timeout=30)
    pids, before = sorted(web_run.pids()), supervisor_rows(web_run)
    for verb in VERBS:
        for token in (None, "not-the-token"):
            status, answer = web_run.api("/api/action", {"verb": verb, "node": 1}, token=token)
            assert status == 401, (verb, status, answer)
    for path in ("/api/state", "/api/timeline", "/api/stream"):
        assert web_run.api(path, token=None)[0] == 401
    time.sleep(0.5)  # time for a fault to show, had one been made
    assert sorted(web_run.pids()) == pids and all(alive(p) for p in pids)
    assert supervisor_rows(web_run) == before


def test_the_state_is_the_status_rows_and_the_committed_positions_and_a_get_changes_nothing(web_run):
    before, pids = supervisor_rows(web_run), sorted(web_run.pids())
    for _ in range(20):
        status, state = web_run.api("/api/state")
        assert status == 200
    assert supervisor_rows(web_run) == before and sorted(web_run.pids()) == pids
    assert [r["id"] for r in state["nodes"]] == [0, 1, 2, 3, 4]
    assert all(set(r) == set(ROW_KEYS) for r in state["nodes"])
    assert {r["pid"] for r in state["nodes"]} == set(pids)
    leader = [r["id"] for r in state["nodes"] if r["role"] == "leader"]
    assert leader == [state["leader"]] and state["term"] >= 1
    assert sorted(p["agent"] for p in state["positions"]) == [0, 1, 2, 3, 4]
    assert {"x", "y", "goal_x", "goal_y", "error"} <= set(state["positions"][0])
    # The positions are the frame's committed rows, as the leader's positions.csv holds them.
    frame = state["position_frame"]
    lines = (web_run.run / "nodes" / str(state["leader"]) / "positions.csv").read_text().splitlines()
    written = {int(line.split(",")[1]): float(line.split(",")[2]) for line in lines[1:]
               if line.split(",")[0] == str(frame)}
    assert written == {p["agent"]: p["x"] for p in state["positions"]}
    assert web_run.api("/api/state?frame=3")[0] == 400  # a live view has only its present


def test_the_stream_sends_a_state_for_each_new_frame(web_run):
    request = urllib.request.Request(f"http://{HOST}:{web_run.port}/api/stream?token={web_run.token}")
    frames = []
    with urllib.request.urlopen(request, timeout=30) as r:
        assert r.headers["Content-Type"].startswith("text/event-stream")
        while len(frames) < 8:
            line = r.readline().decode()
            if line.startswith("data: "):
                import json

                frames.append(json.loads(line[6:])["position_frame"])
    assert frames == sorted(frames) and frames[-1] - frames[0] >= 3


def serve_web(run_dir, port: int) -> tuple[subprocess.Popen, str]:
    """`rafting-cluster web RUN --port P` started, and the URL it printed."""
    server = subprocess.Popen([sys.executable, "-m", "cluster.cli", "web", str(run_dir), "--port", str(port)],
                              stdout=subprocess.PIPE, text=True)
    line = ""
    while not line.startswith("web view: "):
        line = server.stdout.readline()
        if not line:
            server.wait(timeout=10)
            raise AssertionError("`rafting-cluster web` ended without serving")
    return server, line.removeprefix("web view: ").strip()


def test_the_web_verb_serves_a_running_run_from_outside_its_supervisor(web_run):
    port = free_base_port(HOST, 1)
    server, url = serve_web(web_run.run, port)
    try:
        base, token = f"http://{HOST}:{port}", url.split("token=", 1)[1]
        assert token != web_run.token  # a view of its own, with its own token
        assert api(base, "/api/action", {"verb": "pause", "node": 1}, web_run.token)[0] == 401
        status, state = api(base, "/api/state", None, token)
        assert status == 200 and state["live"] and [r["id"] for r in state["nodes"]] == [0, 1, 2, 3, 4]
        node = a_follower(web_run)
        pid = rows_by_id(web_run)[node]["pid"]
        status, answer = api(base, "/api/action", {"verb": "pause", "node": node}, token)
        assert status == 200 and process.state(pid) == process.STOPPED, answer
        status, answer = api(base, "/api/action", {"verb": "resume", "node": node}, token)
        assert status == 200 and process.state(pid) == process.RUNNING, answer
    finally:
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0


def test_the_page_shows_5_agents_and_5_lanes_and_its_kill_button_kills_the_node(web_run, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(web_run.url)
        page.wait_for_function("document.querySelectorAll('.lane').length === 5 && "
                               "document.getElementById('swarm').dataset.agents === '5'", timeout=30000)
        node = a_follower(web_run)
        pid = rows_by_id(web_run)[node]["pid"]
        page.click(f'button[data-verb="kill"][data-node="{node}"]')
        page.wait_for_function(f"document.querySelector('.lane[data-node=\"{node}\"]').dataset.role === 'down'",
                               timeout=30000)
        assert not alive(pid)
        assert page.inner_text(f'.lane[data-node="{node}"] .result').startswith("done: ")
        assert "killed by SIGKILL" in page.inner_text("#outcome")
        assert page.inner_text(f'.lane[data-node="{node}"] .why').startswith("process gone")
        assert errors == []
    finally:
        page.close()
    status, answer = web_run.api("/api/action", {"verb": "restart", "node": node})
    assert status == 200, answer


def cli_refusal(web_run, *verb) -> tuple[int, str]:
    done = cli(*verb, "--run-dir", web_run.run, check=False)
    return done.returncode, done.stderr.strip().removeprefix("rafting-cluster: ")


def test_each_action_has_its_cli_verbs_outcome(web_run):
    node = a_follower(web_run)
    # kill: done (the pid is gone); again: refused as the CLI refuses it, nothing done.
    pid = rows_by_id(web_run)[node]["pid"]
    status, answer = web_run.api("/api/action", {"verb": "kill", "node": node})
    assert status == 200 and answer["ok"] and not alive(pid), answer
    status, answer = web_run.api("/api/action", {"verb": "kill", "node": node})
    code, said = cli_refusal(web_run, "kill", node)
    assert (status, answer["made"]) == (409, False) and code == 1 and said == answer["error"]
    # restart: a new process; again: refused ("already running"), like the CLI.
    status, answer = web_run.api("/api/action", {"verb": "restart", "node": node})
    assert status == 200, answer
    assert alive(rows_by_id(web_run)[node]["pid"])
    status, answer = web_run.api("/api/action", {"verb": "restart", "node": node})
    code, said = cli_refusal(web_run, "restart", node)
    assert status == 409 and code == 1 and said == answer["error"]
    # pause and resume: the process stopped, then running again.
    status, answer = web_run.api("/api/action", {"verb": "pause", "node": node})
    assert status == 200 and process.state(rows_by_id(web_run)[node]["pid"]) == process.STOPPED, answer
    status, answer = web_run.api("/api/action", {"verb": "resume", "node": node})
    assert status == 200 and process.state(rows_by_id(web_run)[node]["pid"]) == process.RUNNING, answer
    # transfer: the node leads.
    wait_for(lambda: rows_by_id(web_run)[node]["role"] in ("follower", "leader"), "the node back", timeout=30)
    status, answer = web_run.api("/api/action", {"verb": "transfer", "node": node})
    assert status == 200, answer
    wait_for(lambda: web_run.api("/api/state")[1]["leader"] == node, f"node {node} leading", timeout=10)
    # isolate and heal: answered once every node applied them.
    other = a_follower(web_run)
    status, answer = web_run.api("/api/action", {"verb": "isolate", "node": other})
    assert status == 200 and str(other) in answer["done"], answer
    status, answer = web_run.api("/api/action", {"verb": "heal"})
    assert status == 200 and answer["done"].startswith("healed"), answer
    # join and leave: a sixth node becomes a member, then leaves.  On a loaded
    # machine the supervisor's own outcome of these two may be a failure (a
    # joined node slow to answer its status, a left one slow to exit); the
    # answer must then say so, as the CLI's exit 1 does -- never 200.
    status, answer = web_run.api("/api/action", {"verb": "join"})
    assert status in (200, 502), answer
    assert 5 in rows_by_id(web_run)
    if status == 502:
        assert answer["ok"] is False and answer["error"].startswith("join 5: "), answer
    status, answer = web_run.api("/api/action", {"verb": "leave", "node": 5})
    assert status in (200, 502), answer
    if status == 502:
        assert answer["ok"] is False and answer["error"].startswith("leave 5: "), answer
    wait_for(lambda: rows_by_id(web_run)[5]["state"] == "left", "node 5 gone", timeout=30)
    assert not alive(rows_by_id(web_run)[5]["pid"])
    # A node that is no node: refused before anything is asked of it.
    status, answer = web_run.api("/api/action", {"verb": "kill", "node": 77})
    code, said = cli_refusal(web_run, "kill", 77)
    assert status == 409 and answer["made"] is False and code == 2, (status, answer, said)


def test_the_replay_of_the_finished_run_moves_with_its_slider(web_run, browser):
    web_run.stop()
    port = free_base_port(HOST, 1)
    server, url = serve_web(web_run.run, port)
    try:
        token = url.split("token=", 1)[1]
        status, answer = api(f"http://{HOST}:{port}", "/api/action", {"verb": "kill", "node": 0}, token)
        assert status == 409 and "finished run" in answer["error"]
        status, timeline = api(f"http://{HOST}:{port}", "/api/timeline", None, token)
        assert status == 200 and timeline["live"] is False and timeline["last_frame"] > 10
        # ?frame=N: the run's committed positions at frame N, as its positions.csv holds them.
        frame = timeline["last_frame"] // 2
        status, state = api(f"http://{HOST}:{port}", f"/api/state?frame={frame}", None, token)
        rows = [line.split(",") for line in (web_run.run / "positions.csv").read_text().splitlines()[1:]]
        assert status == 200 and state["frame"] == frame
        assert {p["agent"]: (p["x"], p["y"]) for p in state["positions"]} == \
            {int(r[1]): (float(r[2]), float(r[3])) for r in rows if r[0] == str(frame)}
        assert api(f"http://{HOST}:{port}", "/api/state?frame=soon", None, token)[0] == 400
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        try:
            page.goto(url)
            page.wait_for_function("document.querySelectorAll('.lane').length >= 5", timeout=30000)
            frames = []
            for fraction in (0.1, 0.5, 0.95):
                t = timeline["duration"] * fraction
                page.eval_on_selector("#slider", "(s, t) => { s.value = String(t); "
                                      "s.dispatchEvent(new Event('input')); }", t)
                # Drawn once the state of the slider's moment is on the canvas.
                page.wait_for_function("Math.abs(+document.getElementById('swarm').dataset.t - "
                                       "+document.getElementById('slider').value) < 1e-6", timeout=30000)
                frames.append(int(page.get_attribute("#swarm", "data-frame")))
            assert frames[0] < frames[1] < frames[2], frames
            # The agents drawn at the last moment are the run's at that frame (the full tier's action
            # test, on the same run before this one, joins a sixth).
            drawn = {int(r[1]) for r in rows if r[0] == str(frames[2])}
            assert page.get_attribute("#swarm", "data-agents") == str(len(drawn)) and len(drawn) >= 5
            # The killed node's lane shows it down in the middle of the run.
            assert "down" in page.evaluate("JSON.stringify(view.lanes)")
        finally:
            page.close()
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=10)
