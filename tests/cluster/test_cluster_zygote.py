"""The zygote (cluster/supervisor/zygote.py): nodes forked from one pre-imported parent
are still separate processes with their own pid, log and exit status, and
they stop when the zygote is gone (the supervisor's orphan protection)."""

import os
import signal
import pytest

from cluster.ports import free_base_port
from cluster.pids import is_node
from cluster.rundir import alive
from cluster.supervisor.zygote import Zygote
from cluster.testbed.processes import wait_for


@pytest.fixture
def zygote(tmp_path):
    z = Zygote(tmp_path)
    yield z
    z.close()


def test_a_forked_node_reports_its_exit_status_and_writes_its_own_log(zygote, tmp_path):
    proc = zygote.spawn(["--id", "0", "--no-such-option"], tmp_path / "node.log")
    assert proc.pid not in (os.getpid(), zygote.pid)
    assert wait_for(lambda: proc.poll() is not None, "the node to exit") and proc.returncode == 2  # argparse's
    assert "rafting-node: error:" in (tmp_path / "node.log").read_text()


def _node_argv(node, port, tmp_path, parent):
    return ["--id", str(node), "--agents", "2", "--base-port", str(port), "--data-dir", str(tmp_path / f"n{node}"),
            "--token-file", str(tmp_path / "token"), "--exit-with-parent", str(parent)]


def test_a_forked_node_is_killed_by_pid_and_stops_with_the_zygote(zygote, tmp_path):
    port = free_base_port("127.0.0.1", 2)
    (tmp_path / "token").write_text("t" * 32 + "\n")
    first = zygote.spawn(_node_argv(0, port, tmp_path, zygote.pid), tmp_path / "n0.log")
    second = zygote.spawn(_node_argv(1, port, tmp_path, zygote.pid), tmp_path / "n1.log")
    wait_for(lambda: "listening" in (tmp_path / "n0.log").read_text(), "node 0 to listen", timeout=20)
    os.kill(first.pid, signal.SIGKILL)
    assert wait_for(lambda: first.poll() is not None, "the kill to be reported") and first.returncode == -signal.SIGKILL
    assert second.poll() is None and alive(second.pid)
    zygote.proc.kill()  # as if the supervisor had died and taken the zygote with it
    zygote.proc.wait()
    try:
        wait_for(lambda: not alive(second.pid), "the orphaned node to stop", timeout=5)
    finally:
        if alive(second.pid):
            os.kill(second.pid, signal.SIGKILL)


def test_a_forked_node_is_known_by_its_run_so_down_and_kill_may_signal_it(zygote, tmp_path):
    """A forked node keeps the zygote's command line, which names the run:
    the pid-reuse check (cluster/pids.py) must take it for this run's node,
    and for no other run's."""
    port = free_base_port("127.0.0.1", 1)
    (tmp_path / "token").write_text("t" * 32 + "\n")
    proc = zygote.spawn(_node_argv(0, port, tmp_path, zygote.pid), tmp_path / "n0.log")
    try:
        wait_for(lambda: "listening" in (tmp_path / "n0.log").read_text(), "node 0 to listen", timeout=20)
        assert is_node(proc.pid, tmp_path)
        other = tmp_path.parent / (tmp_path.name + "-other")
        other.mkdir()
        assert not is_node(proc.pid, other)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            wait_for(lambda: proc.poll() is not None, "the node to exit")
