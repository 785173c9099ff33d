"""rafting-cluster end to end: real supervisor, real node processes, real faults
injected from outside, as a user's chaos script would."""

from __future__ import annotations

import json
import os
import signal
import socket
from pathlib import Path

import pytest

from cluster.ports import free_base_port
from cluster.rundir import alive
from rafting.records import read_rows
from cluster.testbed.processes import cli, wait_for
from rafting.settings import Settings
from tests.detached import Detached, read_pid

HOST = "127.0.0.1"
def statuses(run: Path) -> list[dict]:
    return json.loads(cli("status", "--json", "--run-dir", run).stdout)


def leader_of(run: Path) -> dict | None:
    leaders = [s for s in statuses(run) if s.get("role") == "leader"]
    return max(leaders, key=lambda s: s["term"]) if leaders else None


class Up(Detached):
    """`rafting-cluster up --detach` in a temporary run directory, always
    brought down again -- and every pid it started checked gone."""

    def frames_of(self, node_id: int) -> list[int]:
        rows = read_rows(self.run / "nodes" / str(node_id) / "positions.csv")
        return sorted({int(r["frame"]) for r in rows})


def _contiguous(frames: list[int]) -> bool:
    return frames == list(range(frames[0], frames[-1] + 1))


@pytest.mark.timeout(120)
def test_up_converges_to_a_pentagon_and_writes_the_run_directory(tmp_path):
    base = free_base_port(HOST, 5)
    run = tmp_path / "run"
    done = cli("up", "--agents", 5, "--frames", 60, "--base-port", base, "--run-dir", run, "--quiet",
               "--heartbeat-ms", 40, "--connect-timeout", 0.5, timeout=90)
    assert "run directory" in done.stdout
    # [raft] and [net] options of `up` reach each node process (its settings.toml is what it parsed).
    node = Settings.from_file(run / "nodes" / "3" / "settings.toml")
    assert node.raft.in_ticks().heartbeat_ticks == 4 and node.net.connect_timeout == 0.5
    for name in ("cluster.toml", "events.csv", "positions.csv", "summary.json", "token"):
        assert (run / name).is_file(), name
    assert len(list((run / "figures").glob("*.png"))) >= 4
    for node in range(5):
        for name in ("node.log", "pid", "applied.csv", "positions.csv", "events.csv"):
            assert (run / "nodes" / str(node) / name).is_file()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["converged"] is True
    last = [r for r in read_rows(run / "positions.csv") if r["frame"] == "60"]
    assert len(last) == 5 and max(float(r["error"]) for r in last) < 0.02
    assert cli("check", run).returncode == 0
    assert not [p for p in (read_pid(run / "nodes" / str(n) / "pid") for n in range(5)) if alive(p)]


@pytest.mark.timeout(120)
def test_kill_9_of_the_leader_from_outside_gives_a_new_leader_and_contiguous_frames(tmp_path):
    with Up(tmp_path, 3) as up:
        first = wait_for(lambda: (l := leader_of(up.run)) and l["frame"] >= 10 and l, "frame 10")
        os.kill(first["pid"], signal.SIGKILL)  # not through the supervisor: as a user would
        second = wait_for(lambda: (l := leader_of(up.run)) and l["id"] != first["id"] and l, "a new leader")
        wait_for(lambda: (l := leader_of(up.run)) and l["frame"] >= second["frame"] + 10, "frames going on")
        for node in {0, 1, 2} - {first["id"]}:
            assert _contiguous(up.frames_of(node))
        events = list(read_rows(up.run / "events.csv"))
        assert any(e["type"] == "exit" and e["node"] == str(first["id"]) and "SIGKILL" in e["detail"] for e in events)

        # The killed node, restarted, catches up from its data directory.
        cli("restart", first["id"], "--run-dir", up.run)
        def caught_up():
            now = {s["id"]: s for s in statuses(up.run)}  # one snapshot of every node
            leads = [s for s in now.values() if s.get("role") == "leader"]
            return leads and (now[first["id"]].get("applied") or 0) >= leads[0]["commit"] - 2

        wait_for(caught_up, "the restarted node to catch up", timeout=20)
        # Issue 20 item 5: the leader's nextIndex/matchIndex of each follower, in status --json and its table.
        now = statuses(up.run)
        lead = max((s for s in now if s.get("role") == "leader"), key=lambda s: s["term"])
        assert set(lead["followers"]) == {"0", "1", "2"} - {str(lead["id"])}
        for s in now:
            if s["id"] != lead["id"]:
                assert s["next_index"] > s["match_index"] >= 1, s
                assert s["replication"] in ("probe", "replicate", "snapshot")
        assert "next/match" in cli("status", "--run-dir", up.run).stdout
        # Across the restart: a restart row, then what it applies again -- what it applied before.
        rows = list(read_rows(up.run / "nodes" / str(first["id"]) / "applied.csv"))
        (at,) = [i for i, r in enumerate(rows) if r["kind"] == "restart"]
        before = {r["index"]: r for r in rows[:at]}
        again = [r for r in rows[at + 1:] if r["index"] in before]
        assert again and all(before[r["index"]] == r for r in again)
    # Issue 17 item 10: the kill from outside is a failover like one the
    # supervisor makes (summary.json had "failovers": [] and no median).
    summary = json.loads((up.run / "summary.json").read_text())
    (failover,) = summary["failovers"]
    assert failover["node"] == first["id"] and failover["new_leader"] == second["id"]
    assert 0 < failover["to_leader_s"] < 2.0 and summary["failover_median_s"]["to_leader"] == failover["to_leader_s"]
    print(f"kill -9 from outside: a new leader after {failover['to_leader_s'] * 1000:.0f} ms")
    # Issue 20 items 5 and 6: the survivor that did not win voted for the new leader, and said so; the run's
    # figures have its timeline.
    rows = list(read_rows(up.run / "events.csv"))
    voter = ({0, 1, 2} - {first["id"], second["id"]}).pop()
    assert any(r["type"] == "vote" and r["node"] == str(voter) and r["detail"].startswith(f"granted to {second['id']}")
               for r in rows)
    assert (up.run / "figures" / "timeline.png").is_file()


@pytest.mark.timeout(120)
def test_a_join_grows_the_polygon(tmp_path):
    with Up(tmp_path, 3) as up:
        wait_for(lambda: (l := leader_of(up.run)) and l["frame"] >= 5, "frame 5")
        cli("join", "--run-dir", up.run)
        wait_for(lambda: (l := leader_of(up.run)) and 3 in l["voters"], "node 3 to become a voter", timeout=20)
        wait_for(lambda: (l := leader_of(up.run)) and l["max_error"] is not None and l["max_error"] < 0.05
                 and len([s for s in statuses(up.run) if s.get("frame")]) == 4, "a square", timeout=30)
        status = leader_of(up.run)
        assert sorted(status["voters"]) == [0, 1, 2, 3]


@pytest.mark.timeout(120)
def test_join_count_2_prints_one_line_per_node_with_the_role_it_really_has(tmp_path):
    # It printed one line, for the last node only, with the role the
    # leader's cached status gave it: "a learner (the voting set is full)"
    # while status showed both promoted before the command returned.
    with Up(tmp_path, 3) as up:
        wait_for(lambda: leader_of(up.run), "a leader")
        done = cli("join", "--count", 2, "--run-dir", up.run)
        assert done.stdout.splitlines() == ["node 3 joined the cluster as a voter, and the formation",
                                            "node 4 joined the cluster as a voter, and the formation"]
        assert {s["id"]: s["membership"] for s in statuses(up.run)} == dict.fromkeys(range(5), "voter")


@pytest.mark.timeout(60)
def test_sigkill_of_the_supervisor_leaves_no_node_behind(tmp_path):
    with Up(tmp_path, 3) as up:
        wait_for(lambda: leader_of(up.run), "a leader")
        pids = up.pids()
        os.kill(read_pid(up.run / "supervisor.pid"), signal.SIGKILL)
        wait_for(lambda: not [p for p in pids if alive(p)], "the nodes to notice and exit", timeout=5)


def test_bad_command_lines_get_one_line_and_a_non_zero_exit(tmp_path):
    cases = [
        (["up", "--agents", "0", "--run-dir", tmp_path / "a"], "agents must be at least 1"),
        (["status", "--run-dir", tmp_path / "missing"], "no run directory"),
        (["run", tmp_path / "nope.toml"], "No such file"),
    ]
    for args, message in cases:
        done = cli(*args, check=False)
        assert done.returncode != 0 and message in done.stderr, (args, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "a").exists()  # nothing half-started


def test_a_busy_port_is_refused_before_anything_starts(tmp_path):
    base = free_base_port(HOST, 3)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((HOST, base + 1))
        s.listen()
        done = cli("up", "--agents", 3, "--base-port", base, "--run-dir", tmp_path / "run", "--detach", check=False)
    assert done.returncode != 0 and f"port {base + 1}" in done.stderr and "busy" in done.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.timeout(60)
def test_unknown_node_and_second_up_on_a_run_in_use(tmp_path):
    with Up(tmp_path, 3) as up:
        done = cli("kill", "7", "--run-dir", up.run, check=False)
        assert done.returncode != 0 and "no node 7" in done.stderr
        again = cli("up", "--agents", 3, "--base-port", free_base_port(HOST, 3), "--run-dir", up.run,
                    "--detach", check=False)
        assert again.returncode != 0 and "in use" in again.stderr
