"""The web view's command line: a busy port is refused before anything
starts, and `web` on a run with nothing to replay says so."""

from __future__ import annotations

import socket

from cluster.ports import free_base_port
from cluster.testbed.processes import cli

HOST = "127.0.0.1"


def test_up_with_a_busy_web_port_is_refused_before_anything_starts(tmp_path):
    with socket.socket() as busy:
        busy.bind((HOST, 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = cli("up", "--agents", 1, "--base-port", free_base_port(HOST, 2), "--run-dir", tmp_path / "run",
                   "--web", port, check=False)
    assert done.returncode == 2
    assert f"port {port} on 127.0.0.1 is busy: choose another --web PORT" in done.stderr
    assert not (tmp_path / "run").exists()


def test_web_of_a_run_without_frames_says_there_is_nothing_to_replay(tmp_path):
    run = tmp_path / "run"
    (run / "nodes" / "0").mkdir(parents=True)
    (run / "cluster.toml").write_text("[cluster]\nagents = 1\n")
    (run / "token").write_text("t" * 32)
    done = cli("web", run, "--port", free_base_port(HOST, 1), check=False)
    assert done.returncode == 1 and "has no frames to replay" in done.stderr, done.stderr
