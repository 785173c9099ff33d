"""A bounded voting set, for real: 30 agent processes of which 3 are Raft
voters and 27 learners.  The leader (a voter) is killed and stays down, so
the supervisor promotes the most caught-up learner, then demotes the dead
voter (cluster/voters.py); a learner is killed too.  The run must pass
`rafting-cluster check` (every node's applied log and positions agree), keep
3 voters, and record the promotion and the demotion in events.csv."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cluster.launch import free_base_port
from rafting.records import read_rows

REPO = Path(__file__).resolve().parents[2]

SCENARIO = """
[scenario]
name = "voters"
description = "30 agents, 3 voters: a voter (the leader) and a learner are killed for good"
frames = {frames}

[cluster]
agents = 30
voters = 3
base_port = {port}

[[action]]
frame = 15
do = "kill"
node = "leader"

[[action]]
frame = 30
do = "kill"
node = 29

[expect]
events = ["simulate failure", "promote", "demote"]
"""


@pytest.mark.timeout(400)
def test_thirty_agents_three_voters_survive_a_voter_kill_and_a_learner_kill(tmp_path):
    path = tmp_path / "voters.toml"
    path.write_text(SCENARIO.format(frames=70, port=free_base_port("127.0.0.1", 32)))
    run_dir = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cluster.cli", "run", str(path), "--run-dir", str(run_dir),
                           "--quiet", "--timeout", "330"], capture_output=True, text=True, timeout=380, cwd=REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "scenario voters: passed" in done.stdout
    verdict = subprocess.run([sys.executable, "-m", "cluster.cli", "check", str(run_dir)], capture_output=True,
                             text=True, timeout=120, cwd=REPO)
    assert verdict.returncode == 0 and "PASS" in verdict.stdout, verdict.stdout + verdict.stderr

    events = list(read_rows(run_dir / "events.csv"))
    killed = [int(e["node"]) for e in events if e["type"] == "simulate failure"]
    assert len(killed) == 2 and killed[0] < 3 and killed[1] == 29
    promoted = [int(e["node"]) for e in events if e["type"] == "promote"]
    demoted = [int(e["node"]) for e in events if e["type"] == "demote"]
    assert len(promoted) == 1 and 3 <= promoted[0] < 29, promoted
    assert demoted == [killed[0]]
    # Promote first, then demote: the order of the supervisor's records.
    order = [e["type"] for e in events if e["type"] in ("promote", "demote")]
    assert order == ["promote", "demote"]

    statuses = [json.loads(p.read_text()) for p in (run_dir / "nodes").glob("*/status.json")]
    leader = max((s for s in statuses if s.get("role") == "leader"), key=lambda s: s["term"])
    assert sorted(leader["voters"]) == sorted({0, 1, 2, promoted[0]} - {killed[0]})
    assert killed[0] in leader["learners"] and 29 in leader["learners"]
    assert {s["membership"] for s in statuses if s["id"] == promoted[0]} == {"voter"}
