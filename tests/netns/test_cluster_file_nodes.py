"""`rafting-node --cluster FILE --id N` without a supervisor, as on separate
machines (here on loopback ports): the founders come from the file, `status
--cluster FILE` asks them, and a node that is not in the file joins with its
own address, which reaches the others through the configuration entry that
adds it (Raft §6) -- no file is edited."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

from cluster.ports import free_base_port
from cluster.rundir import alive
from rafting.net import admin_request_sync
from cluster.testbed.processes import wait_for
from cluster.testbed.processes import REPO, cli

HOST = "127.0.0.1"


def test_nodes_found_a_cluster_from_the_file_and_a_new_node_joins_with_its_own_address(tmp_path):
    base = free_base_port(HOST, 4)
    path = tmp_path / "cluster.toml"
    path.write_text("[nodes]\n" + "".join(f'{i} = "{HOST}:{base + i}"\n' for i in range(3))
                    + '[cluster]\ncluster_id = "file-test"\n')
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    token.chmod(0o600)
    procs = []

    def node(i: int, *extra) -> subprocess.Popen:
        log = open(tmp_path / f"node{i}.log", "wb")
        p = subprocess.Popen([sys.executable, "-m", "rafting.node_cli", "--cluster", path, "--id", str(i),
                              "--data-dir", tmp_path / f"n{i}", "--token-file", token, *extra],
                             stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
        procs.append(p)
        return p

    def status(i: int, port: int | None = None) -> dict:
        return admin_request_sync((HOST, port or base + i), "file-test", "s3cret", {"op": "status"}, timeout=0.5)

    try:
        for i in range(3):
            node(i)
        leader = wait_for(lambda: next((s for s in (status(i) for i in range(3)) if s["role"] == "leader"), None),
                          "a leader", timeout=30)
        def file_status():
            rows = json.loads(cli("status", "--json", "--cluster", path, "--token-file", token).stdout)
            return rows if sum(r.get("role") == "leader" for r in rows) == 1 else None

        rows = wait_for(file_status, "status --cluster to show one leader", timeout=60, poll=0.5)
        assert [r["address"] for r in rows] == [f"{HOST}:{base + i}" for i in range(3)]
        assert all(r["alive"] and r["pid"] for r in rows)
        leader = next(r for r in rows if r["role"] == "leader")

        # Node 3 is in no file; its port is not base+3's neighbour either, so nobody could guess it.
        port3 = free_base_port(HOST, 1)
        node(3, "--join", "--address", f"{HOST}:{port3}")
        wait_for(lambda: status(3, port3), "node 3 to listen", timeout=30)

        def add_learner():
            lead = next(s for s in (status(i) for i in range(3)) if s["role"] == "leader")
            answer = admin_request_sync((HOST, base + lead["id"]), "file-test", "s3cret",
                                        {"op": "add_learner", "id": 3, "address": f"{HOST}:{port3}"}, timeout=2)
            return lead if "index" in answer else None

        leader = wait_for(add_learner, "the leader to add node 3", timeout=30)
        wait_for(lambda: status(3, port3)["applied"] >= status(leader["id"])["commit"] > 0, "node 3 to catch up",
                 timeout=30)
        assert 3 in status(leader["id"])["learners"]
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert not [p.pid for p in procs if alive(p.pid)]
