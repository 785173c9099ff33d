"""The in-process cluster itself (cluster/testbed/inprocess.py): a crash
says nothing and the node comes back on its own disk, a stop is a clean
one, each node's log is its own, and nothing is left behind -- no thread,
no file, no port -- when it stops, even by a node that could not listen."""

from __future__ import annotations

import os
import re
import socket
import threading
from pathlib import Path

from cluster.record.check import check, passed
from cluster.testbed.inprocess import InProcessCluster
from rafting.agent import EXIT_NET
from rafting.records import read_rows
from tests.node_files import FAST, assert_logs_agree, frame_of


def _open_files_under(path: Path) -> list[str]:
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue  # the directory's own descriptor, closed by now
        if target.startswith(str(path)):
            out.append(target)
    return out


def test_a_crashed_node_says_nothing_and_comes_back_on_its_own_disk(cluster):
    c = cluster(3, formation=FAST)
    c.start()
    leader = c.wait_leader()
    c.wait_until(lambda: frame_of(c, leader) >= 5, "frame 5", timeout=20)
    c.crash(leader)
    assert not c.running(leader) and c.exit_code(leader) is None
    assert c.rows(leader, "events.csv")[-1]["type"] != "stop"  # no last words
    assert [r["type"] for r in c.rows(leader, "events.csv")].count("start") == 1
    new = c.wait_leader([i for i in c.ids if i != leader], timeout=20)
    c.start_node(leader)
    target = c.status(new)["applied"]
    c.wait_until(lambda: c.status(leader)["applied"] >= target, "the crashed node to catch up", timeout=20)
    recovered = re.findall(r"recovered term (\d+), vote \S+, snapshot through \d+, entries \d+\.\.(\d+)",
                           c.log_text(leader))
    assert len(recovered) == 2 and int(recovered[1][0]) >= 1 and int(recovered[1][1]) >= 5, recovered
    assert c.stop() == [] and [c.exit_code(i) for i in c.ids] == [0, 0, 0]
    assert all(c.rows(i, "events.csv")[-1]["detail"] == "exit code 0" for i in c.ids)
    assert_logs_agree(c, c.ids)
    failures = [r for r in read_rows(c.run.events_file) if r["type"] == "simulate failure"]
    assert [(int(r["node"]), r["detail"]) for r in failures] == [(leader, "crashed in-process")]
    verdicts = check(c.run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)


def test_each_node_logs_to_its_own_node_log(cluster):
    c = cluster(2)
    c.start()
    c.wait_leader()
    c.stop()
    for i in c.ids:
        text = c.log_text(i)
        assert f"node {i} listening on" in text, text
        assert f"node {1 - i} listening on" not in text, text
        own = rf"\S+ \S+ node {i} (INFO|WARNING|ERROR|CRITICAL) "
        assert all(re.match(own, line) for line in text.splitlines()), text


def test_a_stopped_cluster_leaves_no_thread_file_or_port_behind(tmp_path):
    threads = set(threading.enumerate())
    c = InProcessCluster(tmp_path / "run", 2)
    host, port = c.address(1)
    with socket.socket() as blocker:  # node 1 cannot listen: it must still leave nothing open
        blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        blocker.bind((host, port))
        blocker.listen()
        c.start()
        assert c.wait_exit(1, timeout=10) == EXIT_NET
        assert "in use" in c.log_text(1)
        kept = [f for f in _open_files_under(c.node_dir(1)) if not f.endswith("node.log")]  # the harness's own
        assert not kept, f"a node that could not listen kept its files open: {kept}"
    c.wait_until(lambda: c.status(0)["role"], "node 0 to answer")  # alone of two, it cannot lead
    assert c.stop() == []
    assert set(threading.enumerate()) == threads, "the loop's thread is still there"
    assert not _open_files_under(tmp_path), _open_files_under(tmp_path)
    for i in c.ids:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(c.address(i))  # nobody listens there any more
    assert c.stop() == []  # once is enough, twice is harmless
