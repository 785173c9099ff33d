"""Pid reuse: `down` and `kill` signal a pid named by a pid file only if it is
a rafting process of this run (cluster/pids.py).  Every process a test
starts is stopped by the test, by its pid."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cluster import pids
from cluster.rundir import RunDir
from tests.cluster.synthetic import build_run


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cluster.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


@pytest.fixture
def procs():
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.wait(5)


def _sleeper(procs, argv) -> subprocess.Popen:
    p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs.append(p)
    deadline = time.monotonic() + 5
    while pids.cmdline(p.pid) != argv and time.monotonic() < deadline:  # until exec is done
        time.sleep(0.01)
    return p


def _stale_run(tmp_path: Path, pid: int) -> RunDir:
    run, _, _ = build_run(tmp_path / "run", agents=2, frames=3)
    for node in run.node_ids():
        (run.node_dir(node) / "pid").write_text(f"{pid}\n")
    run.supervisor_pid_file.write_text(f"{pid}\n")
    return run


def test_down_spares_an_unrelated_process_named_by_a_stale_pid_file(tmp_path, procs):
    other = _sleeper(procs, ["sleep", "60"])
    run = _stale_run(tmp_path, other.pid)
    done = _cli("down", "--run-dir", run.path)
    time.sleep(0.2)
    assert other.poll() is None, f"`down` killed an unrelated process:\n{done.stdout}{done.stderr}"
    assert "0 stray node(s) stopped" in done.stdout, done.stdout + done.stderr


def test_kill_refuses_a_pid_that_is_not_this_runs_node(tmp_path, procs):
    other = _sleeper(procs, ["sleep", "60"])
    run = _stale_run(tmp_path, other.pid)
    # Without a supervisor `kill` signals by pid only in a hand-started run
    # (no cluster.toml): there the pid file is all it has to go by.
    run.config_file.unlink()
    run.supervisor_pid_file.unlink()
    run.token_file.write_text("a-secret-token\n")
    done = _cli("kill", "0", "--run-dir", run.path)
    time.sleep(0.2)
    assert other.poll() is None, "`kill` signalled an unrelated process"
    assert done.returncode != 0 and "not running" in done.stderr, done.stdout + done.stderr


def test_a_node_of_another_run_is_not_ours(tmp_path, procs):
    """Same program, other run directory: still not ours to signal."""
    script = tmp_path / "bin" / "rafting-node"
    script.parent.mkdir()
    script.write_text("import time\ntime.sleep(60)\n")
    elsewhere = tmp_path / "other-run" / "nodes" / "0"
    node = _sleeper(procs, [sys.executable, str(script), "--data-dir", str(elsewhere)])
    run = _stale_run(tmp_path, node.pid)
    assert not pids.is_node(node.pid, run.path)
    assert pids.is_node(node.pid, tmp_path / "other-run")
    _cli("down", "--run-dir", run.path)
    assert node.poll() is None


def test_down_still_stops_this_runs_stray_node(tmp_path, procs):
    """The check lets through what it should: a node of this run whose
    supervisor is gone is stopped by `down` (relative paths resolved
    against the node's working directory)."""
    run, _, _ = build_run(tmp_path / "run", agents=1, frames=3)
    script = tmp_path / "rafting-node"
    script.write_text("import time\ntime.sleep(60)\n")
    argv = [sys.executable, str(script), "--data-dir", "run/nodes/0"]
    node = subprocess.Popen(argv, cwd=tmp_path, stdin=subprocess.DEVNULL)
    procs.append(node)
    deadline = time.monotonic() + 5
    while pids.cmdline(node.pid) != argv and time.monotonic() < deadline:
        time.sleep(0.01)
    (run.node_dir(0) / "pid").write_text(f"{node.pid}\n")
    assert RunDir(run.path).node_pid(0) == node.pid
    done = _cli("down", "--run-dir", run.path)
    assert node.wait(5) == -signal.SIGTERM, done.stdout + done.stderr
    assert "1 stray node(s) stopped" in done.stdout


def test_a_supervisor_pid_file_older_than_its_process_is_stale(tmp_path, procs):
    """A foreground `up` need not name its run directory; then the process
    must have started before its pid file was written (a reused pid did not)."""
    run, _, _ = build_run(tmp_path / "run", agents=1, frames=3)
    script = tmp_path / "cluster.cli"
    script.write_text("import time\ntime.sleep(60)\n")
    sup = _sleeper(procs, [sys.executable, str(script), "up"])
    run.supervisor_pid_file.write_text(f"{sup.pid}\n")
    assert RunDir(run.path).supervisor_pid() == sup.pid  # written after it started: its own
    old = time.time() - 3600
    os.utime(run.supervisor_pid_file, (old, old))
    assert RunDir(run.path).supervisor_pid() is None  # written an hour before it started: stale
    _cli("down", "--run-dir", run.path)
    assert sup.poll() is None
