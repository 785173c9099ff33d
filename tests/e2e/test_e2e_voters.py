"""A bounded voting set, for real: 30 agent processes of which 3 are Raft
voters and 27 learners.  The leader (a voter) is killed and stays down, so
the supervisor demotes the dead voter, then promotes the most caught-up
learner (cluster/supervisor/voters.py); a learner is killed too.  The run must pass
`rafting-cluster check` (every node's applied log and positions agree), keep
3 voters, and record the promotion and the demotion in events.csv.  And 30
agents of which 5 vote: two voters killed, the voting set back to 5
caught-up voters within 10 s, then the leader killed: a new leader within
1 s (issue 17)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cluster.ports import free_base_port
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
    # Demote first, then promote: the order of the supervisor's records.
    order = [e["type"] for e in events if e["type"] in ("promote", "demote")]
    assert order == ["demote", "promote"]

    statuses = [json.loads(p.read_text()) for p in (run_dir / "nodes").glob("*/status.json")]
    leader = max((s for s in statuses if s.get("role") == "leader"), key=lambda s: s["term"])
    assert sorted(leader["voters"]) == sorted({0, 1, 2, promoted[0]} - {killed[0]})
    assert killed[0] in leader["learners"] and 29 in leader["learners"]
    assert {s["membership"] for s in statuses if s["id"] == promoted[0]} == {"voter"}


def _nice(pid: int) -> tuple[int, int | None]:
    """A process's nice and, under autogroup scheduling, its session's."""
    nice = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])
    try:
        session = int(Path(f"/proc/{pid}/autogroup").read_text().split()[-1])
    except FileNotFoundError:
        session = None
    return nice, session


@pytest.mark.timeout(400)
def test_thirty_agents_five_voters_two_voters_killed_then_the_leader(tmp_path):
    """Issue 17: two voters killed, the voting set is back to 5 caught-up voters
    within 10 s (demoted first, then promoted: no change needs a promotee);
    then the leader killed: a new leader within 1 s, frames go on, `check`
    passes.  The figures are printed (pytest -s)."""
    from cluster.cli.control import ask_supervisor
    from cluster.rundir import RunDir
    from cluster.testbed.processes import wait_for
    from cluster.supervisor.voters import CAUGHT_UP_S
    from rafting.net import NetError, admin_request_sync
    from tests.e2e.test_e2e_cluster import Up

    with Up(tmp_path, 30, "--voters", 5) as up:
        run = RunDir.open(up.run)
        settings, token = run.settings(), run.token()

        def status(n: int) -> dict | None:
            try:
                return admin_request_sync(run.address(n, settings), settings.cluster.cluster_id, token, {"op": "status"},
                                          0.5)
            except (NetError, OSError):
                return None

        def leader_among(ids) -> dict | None:
            leaders = [s for s in map(status, ids) if s and s["role"] == "leader"]
            return max(leaders, key=lambda s: s["term"]) if leaders else None

        first = wait_for(lambda: (l := leader_among(range(5))) and l["frame"] >= 20 and l, "frame 20", timeout=60)
        a, b = [v for v in first["voters"] if v != first["id"]][:2]
        began = time.monotonic()
        for victim in (a, b):
            ask_supervisor(run, {"verb": "kill", "node": victim})  # through the supervisor: the run records it
        commits: list[tuple[float, int]] = []  # the leader's commit index as the test sees it

        def five_caught_up_voters() -> dict | None:
            st = leader_among(first["voters"])
            if st is None:
                return None
            now = time.monotonic()
            commits.append((now, st["commit"]))
            floor = max([c for t, c in commits if t <= now - CAUGHT_UP_S], default=None)
            voters = set(st["voters"])
            if len(voters) != 5 or voters & {a, b} or st["config_index"] > st["commit"] or floor is None:
                return None
            behind = [v for v in voters - {st["id"]} if st["progress"][str(v)] < floor]
            return None if behind else st

        back = wait_for(five_caught_up_voters, "5 caught-up voters", timeout=30)
        to_five_voters = time.monotonic() - began
        promoted = sorted(set(back["voters"]) - set(first["voters"]))
        events = list(read_rows(up.run / "events.csv"))
        order = [(e["type"], int(e["node"])) for e in events if e["type"] in ("promote", "demote")]
        assert order == [("demote", a), ("demote", b)] + [("promote", p) for p in promoted] or \
            order == [("demote", a), ("demote", b)] + [("promote", p) for p in reversed(promoted)], order
        # The promoted learners took their CPU priority back (process and session).
        pids = {p: (status(p) or {}).get("pid") for p in promoted}
        wait_for(lambda: all(_nice(pid) in ((0, 0), (0, None)) for pid in pids.values()),
                 f"the promoted voters at nice 0 (now {[_nice(pid) for pid in pids.values()]})", timeout=5)

        old = back
        killed_at = time.monotonic()
        ask_supervisor(run, {"verb": "kill", "node": old["id"], "wait": False})
        others = sorted(set(old["voters"]) - {old["id"]})
        new = wait_for(lambda: (l := leader_among(others)) and l["term"] > old["term"] and l, "a new leader",
                       timeout=10, poll=0.005)
        to_new_leader = time.monotonic() - killed_at
        print(f"\n30 agents, 5 voters: back to 5 caught-up voters {to_five_voters:.2f} s after killing voters "
              f"{a} and {b} (promoted {promoted}); leader {old['id']} killed: leader {new['id']} "
              f"{to_new_leader:.3f} s later (term {old['term']} -> {new['term']})")
        wait_for(lambda: (l := leader_among(others)) and l["frame"] >= new["frame"] + 20, "frames going on",
                 timeout=30)
        assert to_five_voters <= 10.0, f"{to_five_voters:.2f} s to 5 caught-up voters"
        assert to_new_leader <= 1.0, f"{to_new_leader:.3f} s to a new leader"
    verdict = subprocess.run([sys.executable, "-m", "cluster.cli", "check", str(up.run)], capture_output=True,
                             text=True, timeout=120, cwd=REPO)
    assert verdict.returncode == 0 and "PASS" in verdict.stdout, verdict.stdout + verdict.stderr
