"""The failure table tells the truth at 30 agents (issue 22): a run of 30
agent processes, 5 of them voters, logs a `failure` row for each node that
is killed -- a learner, a follower voter, the leader -- and for no other
node, neither while 25 learners connect at start-up nor while the
supervisor stops them all at the end (cluster/record/failures.py holds
each row against the faults).  The learner killed is the first started
(node 5), long after the leader has heard it: a node killed before it was
ever heard is named only once the start-up bound is over
(rafting/agent/silence.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cluster.ports import free_base_port
from cluster.record.failures import judge
from cluster.record.run import Run
from cluster.rundir import RunDir

REPO = Path(__file__).resolve().parents[2]

SCENARIO = """
[scenario]
name = "failure-table"
description = "30 agents, 5 voters: a learner, a follower voter and the leader are killed for good"
frames = 90

[cluster]
agents = 30
voters = 5
base_port = {port}

[[action]]
frame = 30
do = "kill"
node = 5

[[action]]
frame = 50
do = "kill"
node = "follower"

[[action]]
frame = 70
do = "kill"
node = "leader"
"""


@pytest.mark.timeout(400)
def test_thirty_agents_log_a_failure_row_for_each_killed_node_and_for_no_other(tmp_path):
    path = tmp_path / "failure-table.toml"
    path.write_text(SCENARIO.format(port=free_base_port("127.0.0.1", 32)))
    run_dir = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cluster.cli", "run", str(path), "--run-dir", str(run_dir),
                           "--quiet", "--timeout", "330"], capture_output=True, text=True, timeout=380, cwd=REPO)
    table = judge(Run.of(RunDir(run_dir)).events)
    assert [(e.node, e.detail, e.frame) for e in table.unexplained] == []
    kills = [d for d in table.detections if d.fault.type == "simulate failure"]
    killed = [d.fault.node for d in kills]
    assert len(killed) == 3 and killed[0] == 5 and all(0 <= n < 5 for n in killed[1:]), killed
    missing = [d.fault.node for d in kills if d.row is None]
    assert missing == [], f"killed and never named failed: {missing}"
    assert done.returncode == 0, done.stdout + done.stderr  # and the run held to its checks
