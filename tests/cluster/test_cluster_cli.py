"""rafting-cluster's command line without a running cluster: help texts,
exit codes and messages, the reading verbs on a finished run (positional,
--run-dir, or runs/latest), their --json, a hand-started run directory, a
run whose supervisor died, and the data fixes of events.csv and summary.json."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cluster.record import report
from cluster.cli import main
from cluster.ports import free_base_port
from rafting.records import read_rows
from tests.cluster.synthetic import T0, Process, build_run, failover_events, supervisor_of

REPO = Path(__file__).resolve().parents[2]


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cluster.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd or REPO, env=os.environ | {"PYTHONPATH": str(REPO)})


def call(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def finished(tmp_path):
    """A finished run (synthetic: no processes) under tmp_path/runs, with runs/latest pointing at it."""
    run, _, _ = build_run(tmp_path / "runs" / "r1", agents=3, frames=60)
    failover_events(run)
    (run.path / "token").write_text("t0ken\n")
    report.finish(run)
    (tmp_path / "runs" / "latest").symlink_to("r1")
    return run


# --- item 8, 9: the command line itself ---------------------------------------------------------


def test_bare_command_prints_its_help_and_version_is_there():
    bare = run_cli()
    assert bare.returncode == 0 and "usage: rafting-cluster" in bare.stdout and "logs" in bare.stdout
    version = run_cli("--version")
    assert version.returncode == 0 and version.stdout.startswith("rafting-cluster ")


def test_the_hidden_supervisor_verb_is_never_listed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["no-such-verb"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "_supervise" not in err and "'logs'" in err and "'pause'" in err and "'resume'" in err
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "_supervise" not in capsys.readouterr().out


def test_help_texts_describe_once_and_name_every_argument(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert out.count("start a swarm, drive it from any shell") == 1
    for verb in ("restart", "leave", "transfer", "kill", "pause", "resume"):
        with pytest.raises(SystemExit):
            main([verb, "--help"])
        text = capsys.readouterr().out
        assert "its id (as `status` lists them), or leader, follower" in " ".join(text.split()), verb
    with pytest.raises(SystemExit):
        main(["up", "--help"])
    up = capsys.readouterr().out
    assert "runs/<timestamp>" in " ".join(up.split()) and "default: runs/latest" not in up
    node = subprocess.run([sys.executable, "-m", "rafting.node_cli", "--help"], capture_output=True, text=True,
                          env=os.environ | {"PYTHONPATH": str(REPO)}, timeout=300)
    assert node.stdout.count("run one agent") == 1


def test_two_agents_get_a_warning_that_they_cannot_survive_a_fault(capsys, tmp_path):
    import socket

    base = free_base_port("127.0.0.1", 2)
    with socket.socket() as s:  # a busy port: `up` warns, then refuses before it starts anything
        s.bind(("127.0.0.1", base))
        s.listen()
        code, _, err = call(capsys, "up", "--agents", 2, "--base-port", base, "--run-dir", tmp_path / "r")
    assert code == 2 and "warning: 2 agents cannot survive a fault" in err and "busy" in err
    assert not (tmp_path / "r").exists()


def test_a_node_outside_the_founders_without_join_is_refused(tmp_path):
    (tmp_path / "token").write_text("t\n")
    done = subprocess.run([sys.executable, "-m", "rafting.node_cli", "--id", "7", "--agents", "5",
                           "--data-dir", tmp_path / "n7", "--token-file", tmp_path / "token"],
                          capture_output=True, text=True, timeout=300, env=os.environ | {"PYTHONPATH": str(REPO)})
    assert done.returncode == 2
    assert "node 7 is not a founding member (founders: 0..4)" in done.stderr and "--join" in done.stderr


# --- items 2, 4: no cluster ------------------------------------------------------------------------


def test_status_from_another_directory_says_where_runs_are_looked_for(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = call(capsys, "status")
    assert code == 2 and out == ""
    assert f"{tmp_path}/runs/latest" in err and "runs are looked for in ./runs/latest" in err and "--run-dir" in err


def test_status_of_a_finished_run_says_so_and_fails(capsys, finished):
    code, out, err = call(capsys, "status", "--run-dir", finished.path)
    assert code == 1 and out == "" and "is finished" in err


def test_status_when_the_supervisor_is_gone_says_so_and_fails(capsys, finished):
    finished.supervisor_pid_file.write_text("999999999\n")  # no such process
    code, _, err = call(capsys, "status", "--json", "--run-dir", finished.path)
    assert code == 1 and "(pid 999999999) is gone" in err and "rafting-cluster down" in err


def test_chaos_without_a_cluster_fails_at_once(capsys, finished):
    began = time.monotonic()
    code, out, err = call(capsys, "chaos", "--seed", 1, "--duration", 30, "--run-dir", finished.path)
    assert code == 2 and time.monotonic() - began < 10 and "chaos needs a running cluster" in err
    assert "skipped" not in out


@pytest.mark.parametrize("verb", ["transfer", "restart", "pause", "resume", "leave", "kill"])
def test_acting_verbs_without_a_supervisor_fail_with_the_reason(capsys, finished, verb):
    code, out, err = call(capsys, verb, 1, "--run-dir", finished.path)
    assert code == 1 and "is finished" in err and out == ""


# --- item 7: reading verbs take RUN or --run-dir, default runs/latest -------------------------------


@pytest.mark.parametrize("verb", ["events", "check", "summary"])
def test_reading_verbs_take_a_positional_run_a_run_dir_or_runs_latest(capsys, finished, verb, monkeypatch):
    monkeypatch.chdir(finished.path.parent.parent)
    outputs = []
    for args in ([finished.path], ["--run-dir", finished.path], []):
        code, out, _ = call(capsys, verb, *args)
        assert code == 0, (verb, args)
        outputs.append(out)
    assert outputs[0] == outputs[1] == outputs[2]
    code, _, err = call(capsys, verb, finished.path, "--run-dir", finished.path.parent)
    assert code == 2 and "two run directories" in err


def test_plot_takes_runs_latest_too(capsys, finished, monkeypatch):
    monkeypatch.chdir(finished.path.parent.parent)
    code, out, _ = call(capsys, "plot")
    assert code == 0 and "overview.png" in out


# --- item 8: --json ----------------------------------------------------------------------------


def test_events_check_and_summary_print_json(capsys, finished):
    code, out, _ = call(capsys, "events", finished.path, "--json")
    rows = json.loads(out)
    origin = rows[0]["wall_time"] - rows[0]["time_s"]  # the run's first row (a routine one, left out here)
    assert code == 0 and origin == pytest.approx(T0) and rows[0]["time_s"] < rows[-1]["time_s"]
    assert all(r["wall_time"] - r["time_s"] == pytest.approx(origin) for r in rows)
    assert {"type", "node", "term", "frame", "address", "detail"} <= set(rows[0])
    assert any(r["type"] == "simulate failure" and r["node"] == 0 and r["frame"] == 35 for r in rows)
    code, out, _ = call(capsys, "check", finished.path, "--json")
    verdict = json.loads(out)
    assert code == 0 and verdict["ok"] is True and verdict["run"] == str(finished.path)
    assert all(p["result"] in ("ok", "skip") for p in verdict["properties"]) and len(verdict["properties"]) >= 4
    code, out, _ = call(capsys, "summary", finished.path, "--json")
    assert code == 0 and json.loads(out)["frames"] == 61


def test_check_json_keeps_a_failure_and_the_exit_code(capsys, finished):
    with open(finished.node_dir(1) / "applied.csv", "a") as f:
        f.write("2,9,step,deadbeef\n")
    code, out, _ = call(capsys, "check", finished.path, "--json")
    assert code == 1 and json.loads(out)["ok"] is False and "fail" in [p["result"] for p in json.loads(out)["properties"]]


# --- item 11: nodes started by hand ------------------------------------------------------------------


def test_a_hand_started_run_directory_is_read_by_check_events_plot(capsys, tmp_path):
    run, _, _ = build_run(tmp_path / "manual", agents=3, frames=50)
    failover_events(run)
    run.config_file.unlink()  # as `rafting-node` leaves it: nodes/<id>/ and a token, no cluster.toml
    (run.path / "token").write_text("a-secret-token\n")
    for verb in ("check", "events", "plot", "summary"):
        code, out, err = call(capsys, verb, run.path)
        assert code == 0, (verb, err)
    assert (run.path / "figures" / "overview.png").is_file()


# --- item 12: a supervisor killed with SIGKILL ----------------------------------------------------


def test_down_after_the_supervisor_died_cleans_up_and_writes_the_report(capsys, tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=50)
    failover_events(run)
    (run.path / "token").write_text("t\n")
    run.supervisor_pid_file.write_text("999999999\n")
    run.control_socket.write_text("")  # what a SIGKILLed supervisor leaves
    code, out, _ = call(capsys, "down", "--run-dir", run.path)
    assert code == 0 and "report written from the nodes' files" in out
    assert not run.control_socket.exists() and not run.supervisor_pid_file.exists()
    assert json.loads(run.summary_file.read_text())["frames"] == 51
    assert (run.figures / "overview.png").is_file() and run.positions_file.is_file()


# --- item 13: the data ---------------------------------------------------------------------------------


def test_events_csv_has_time_since_start_and_wall_time(finished):
    rows = list(read_rows(finished.events_file))
    assert list(rows[0])[:2] == ["time_s", "wall_time"]
    assert float(rows[0]["time_s"]) == 0.0
    for r in rows:
        assert float(r["time_s"]) == pytest.approx(float(r["wall_time"]) - float(rows[0]["wall_time"]), abs=1e-5)
    table = report.events_table(finished)  # the table's time_s is the file's
    kill = next(r for r in rows if r["type"] == "simulate failure")
    assert f"{float(kill['time_s']):.3f}" in table


def test_a_node_event_log_counts_time_from_its_first_row_across_restarts(tmp_path):
    from rafting.records import EventLog

    log = EventLog(tmp_path / "events.csv")
    log.write("start", 0, 1, "h:1", 0)
    log.close()
    time.sleep(0.05)
    log = EventLog(tmp_path / "events.csv")  # a restart appends to the same file
    log.write("start", 5, 1, "h:1", 2)
    log.close()
    first, second = read_rows(tmp_path / "events.csv")
    assert float(first["time_s"]) == 0.0 and float(second["time_s"]) >= 0.05
    assert float(second["wall_time"]) - float(first["wall_time"]) == pytest.approx(float(second["time_s"]), abs=1e-5)


def test_summary_counts_frames_names_the_run_absolutely_and_has_p90(finished, monkeypatch):
    monkeypatch.chdir(finished.path.parent)
    (finished.node_dir(0) / "status.json").write_text(json.dumps(
        {"latency_ms": {"count": 10, "p50": 0.5, "p90": 0.9, "p99": 1.2}}))
    s = report.summary(report.RunDir(Path("r1")), write=False)  # a relative path given
    assert s["run"] == str(finished.path) and Path(s["run"]).is_absolute()
    assert s["frames"] == 61 and s["last_frame"] == 60 and s["first_frame"] == 0
    assert s["commit_latency_ms"]["p90"] == 0.9


def test_the_summary_line_prints_no_python_none(capsys, tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=5)  # too short to converge
    code, out, _ = call(capsys, "summary", run.path)
    assert code == 0 and "None" not in out and "not converged" in out and "6 frames" in out


def test_the_election_expectation_reads_in_plain_words(tmp_path):
    from cluster import scenario

    run, _, _ = build_run(tmp_path / "run", agents=3, frames=60)
    from tests.cluster.synthetic import write_events
    write_events(run, 0, [(0.1, 0, "leader", 0, 1, "")])
    scn = scenario.Scenario(name="x", description="", frames=60, settings=run.settings(),
                            expect={"elections_only_after_faults": True})
    lines = [line for _, line in scenario.judge(scn, run) if "election" in line]
    assert lines == ["1 election, at most 1 allowed: the first, and one per leader loss or hand-over (0)"]


# --- item 6: a node that left is not counted -------------------------------------------------------


def test_the_live_line_does_not_count_a_node_that_left(capsys, tmp_path):
    from cluster.supervisor.supervisor import NodeProc

    sup = supervisor_of(tmp_path / "run", live=True)
    sup.nodes = {0: NodeProc(0, Process()), 1: NodeProc(1, Process()), 2: NodeProc(2, Process(0)),
                 3: NodeProc(3, Process(0), left=True)}
    sup._print_status()
    assert "nodes up 2/3" in capsys.readouterr().out  # node 2 is down and counted, node 3 left and is not
    sup.events.close()


# --- item 5: why a node does not answer, within a stated bound ---------------------------------------


def test_status_says_why_a_node_does_not_answer_and_asks_all_at_once(capsys, tmp_path):
    import socket

    run_dir = tmp_path / "manual"
    (run_dir / "nodes").mkdir(parents=True)
    (run_dir / "token").write_text("t\n")
    base = free_base_port("127.0.0.1", 4)
    mute = []
    for n in range(3):  # listening, never answering: the kernel accepts, nobody reads (as for SIGSTOP)
        s = socket.socket()
        s.bind(("127.0.0.1", base + n))
        s.listen()
        mute.append(s)
    for n in range(4):  # node 3: nothing listens on its port
        (run_dir / "nodes" / str(n)).mkdir()
        (run_dir / "nodes" / str(n) / "address").write_text(f"127.0.0.1:{base + n}\n")
    try:
        began = time.monotonic()
        code, out, _ = call(capsys, "status", "--run-dir", run_dir, "--bound", 1.0, "--json")
        took = time.monotonic() - began
    finally:
        for s in mute:
            s.close()
    rows = json.loads(out)
    assert code == 0 and [r["why"] for r in rows] == ["timeout: no answer within 1 s"] * 3 + ["connection refused"]
    assert took < 2.9  # three nodes hanging for 1 s each, asked at once: not 3 s


def test_status_waits_longer_by_default_the_more_nodes_it_asks():
    """All nodes are asked at once and share the machine with the client: a
    hundred of them on two cores answered in up to 0.8 s, so the default
    bound grows with their number (an explicit --bound is kept)."""
    from cluster.cli.live import _bound
    from cluster.status import BOUND_S, bound_for

    assert bound_for(5) == BOUND_S
    assert bound_for(100) == pytest.approx(2.0)
    assert _bound(argparse.Namespace(bound=None), dict.fromkeys(range(100))) == pytest.approx(2.0)
    assert _bound(argparse.Namespace(bound=0.7), dict.fromkeys(range(100))) == 0.7


# --- issue 17 item 11: small lies of the command line -------------------------------------------


def test_status_rows_of_dead_nodes_carry_every_key_and_the_table_stays_aligned_with_a_pre_candidate():
    from cluster.status import ROW_KEYS, table

    answered = dict.fromkeys(ROW_KEYS) | {"id": 0, "address": "127.0.0.1:4321", "pid": 10, "alive": True,
                                          "state": "running", "role": "pre-candidate", "term": 3, "commit": 12}
    dead = dict.fromkeys(ROW_KEYS) | {"id": 1, "address": "127.0.0.1:4322", "state": "exited",
                                      "why": "process gone"}
    header, first, second, _ = table([answered, dead]).splitlines()
    # Before the fix "pre-candidate" overflowed its column and pushed every
    # later cell to the right of its header.
    for column, value in (("term", "3"), ("commit", "12")):
        end = header.index(column) + len(column)
        assert first[end - len(value):end] == value, (column, header, first)
    assert second.index("process gone") == header.index("why")


def test_status_json_rows_of_nodes_that_do_not_answer_have_role_and_term(capsys, tmp_path):
    run_dir = tmp_path / "manual"
    (run_dir / "nodes" / "0").mkdir(parents=True)
    (run_dir / "token").write_text("t\n")
    base = free_base_port("127.0.0.1", 1)
    (run_dir / "nodes" / "0" / "address").write_text(f"127.0.0.1:{base}\n")  # nothing listens
    code, out, _ = call(capsys, "status", "--run-dir", run_dir, "--json")
    (row,) = json.loads(out)
    assert {"role", "term", "leader", "commit", "applied", "frame"} <= row.keys()
    assert row["role"] is None and row["term"] is None


@pytest.mark.parametrize("word", ["leader", "follower", "next", "last-killed"])
def test_every_verb_that_takes_a_node_takes_the_same_names(word, tmp_path):
    from cluster.cli.control import CliError, parse_target
    from cluster.rundir import RunDir

    run = RunDir(tmp_path / "r")
    assert parse_target(run, word) == word  # the supervisor resolves it, as for a scenario's action
    with pytest.raises(CliError, match="leader, follower, next, last-killed"):
        parse_target(run, "chief")


def test_status_of_a_node_a_full_disk_stopped_says_why(tmp_path):
    """Issue 16 item 6: a node a failure stopped left the reason in its
    status.json; `status` shows it for that process -- not for a later one
    (the pid file names another process, which wrote no reason)."""
    from cluster import status

    run, _, _ = build_run(tmp_path / "run", agents=2, frames=5)
    gone = subprocess.Popen(["true"])
    gone.wait()
    reason = "disk full: No space left on device"
    for node, writer in ((0, gone.pid), (1, gone.pid + 1)):
        (run.node_dir(node) / "pid").write_text(f"{gone.pid}\n")
        (run.node_dir(node) / "status.json").write_text(json.dumps({"id": node, "pid": writer, "stopped": reason}))
    port = free_base_port("127.0.0.1", 2)
    rows = status.snapshot(run, {0: ("127.0.0.1", port), 1: ("127.0.0.1", port + 1)}, "c", "t0ken", bound=0.5)
    assert [(r["state"], r["why"]) for r in rows] == [("exited", f"process gone: {reason}"), ("exited", "process gone")]
    assert rows[0]["stopped"] == reason and rows[1]["stopped"] is None
