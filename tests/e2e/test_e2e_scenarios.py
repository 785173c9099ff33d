"""The paper's scenarios A-G, each run for real (`rafting-cluster run`) and held
to the expectations in its own file; and scenario files that must be refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cluster import scenario

from cluster.supervisor import netns
from cluster.ports import free_base_port

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((REPO / "scenarios").glob("*.toml"))


def test_the_papers_seven_scenarios_are_there():
    assert [p.stem for p in SCENARIOS][:7] == list("ABCDEFG")  # and ours after them (H: an isolated leader)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_scenario_passes_its_own_expectations(path, tmp_path):
    if scenario.load(path).settings.cluster.netns and netns.unavailable():
        pytest.skip(f"scenario {path.stem} runs in network namespaces: {netns.unavailable()}")
    # Same file, other ports: the file's own cluster table is kept otherwise.
    text = path.read_text().replace("[cluster]\n", f"[cluster]\nbase_port = {free_base_port('127.0.0.1', 8)}\n", 1)
    copy = tmp_path / path.name
    copy.write_text(text)
    done = subprocess.run([sys.executable, "-m", "cluster.cli", "run", str(copy), "--run-dir", str(tmp_path / "run"),
                           "--quiet"], capture_output=True, text=True, timeout=170, cwd=REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"scenario {path.stem}: passed" in done.stdout
    assert "FAIL" not in done.stdout


def test_scenario_f_table_has_the_papers_rows_and_no_needless_election(tmp_path):
    """Checked on the run made by the test above would couple tests; F is
    cheap enough to judge from its own file's expectations alone."""
    scn = scenario.load(REPO / "scenarios" / "F.toml")
    assert [(a.frame, a.do, a.node) for a in scn.actions] == [(10, "kill", 1), (20, "restart", 1)]
    assert scn.expect["elections_only_after_faults"] is True
    assert {"simulate failure", "failure", "simulate recovery"} <= set(scn.expect["events"])


BAD = [
    ("[scenario]\nframes = 10\n[cluster]\nagnets = 3\n", "unknown key(s) ['agnets']"),
    ("[scenario]\nframes = 10\n[cluster]\nagents = 'three'\n", "agents: expected int"),
    ("[scenario]\nframes = 0\n", "frames must be a positive"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 20\ndo = 'kill'\nnode = 1\n", "after the run's last frame"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'explode'\nnode = 1\n", "unknown action 'explode'"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'restart'\nnode = 1\n", "node 1 is not down then"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'kill'\nnode = 9\n", "no node 9"),
    ("[scenario]\nframes = 10\n[expect]\npolygon_sides = 3\n", "[expect] unknown key 'polygon_sides'"),
    ("[scenario]\nframes = 10\n[formation]\nk = 30.0\n", "formation"),
    ("[scenario\nframes = 10\n", "not valid TOML"),
    ("[scenario]\nframes = 10\n[raft]\nheartbeat = 40\n", "[raft]: unknown key(s) ['heartbeat']"),
    ("[scenario]\nframes = 10\n[raft]\nheartbeat_ms = 400.0\n", "heartbeat_ms 400"),
    ("[scenario]\nframes = 10\n[net]\nbackoff_max = 0.001\n", "[net]: need 0 < backoff_min <= backoff_max"),
    ("[scenario]\nframes = 10\n[links]\nloss = 1.5\n", "[links]: loss must be a probability in [0, 1]"),
    ("[scenario]\nframes = 10\n[[links.pair]]\na = 0\nb = 0\n", "two different node ids"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'links'\n", "links needs some of delay_ms"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'links'\nloss = 2.0\n", "loss must be a probability"),
    ("[scenario]\nframes = 10\n[[action]]\ndo = 'links'\nrange = 1.0\n", "needs a frame or at_s"),
    ("[scenario]\nframes = 10\n[[action]]\nat_s = 3.0\ndo = 'kill'\nnode = 1\n", "at_s belong(s) to links"),
    ("[scenario]\nframes = 10\n[[action]]\nframe = 2\ndo = 'links'\nloss = 0.1\npair = [0, 9]\n", "no node 9"),
]


@pytest.mark.parametrize("text, reason", BAD, ids=[r for _, r in BAD])
def test_a_bad_scenario_file_is_refused_with_file_key_and_reason(tmp_path, text, reason):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(scenario.ScenarioError) as caught:
        scenario.load(path)
    assert reason in str(caught.value) and str(path) in str(caught.value)


@pytest.mark.timeout(120)
def test_a_partition_and_its_heal_from_a_scenario_file(tmp_path):
    """Node 0 is cut off from the others for 15 frames: the majority side goes
    on (electing a leader if 0 led), and after the heal everyone agrees."""
    path = tmp_path / "partition.toml"
    path.write_text(f"""
[scenario]
name = "partition"
frames = 60

[cluster]
agents = 3
base_port = {free_base_port('127.0.0.1', 4)}

[[action]]
frame = 10
do = "partition"
group = [0]

[[action]]
frame = 25
do = "heal"

[expect]
polygon_order = 3
converged = true
events = ["partition", "heal"]
""")
    done = subprocess.run([sys.executable, "-m", "cluster.cli", "run", str(path), "--run-dir", str(tmp_path / "run"),
                           "--quiet"], capture_output=True, text=True, timeout=110, cwd=REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    check = subprocess.run([sys.executable, "-m", "cluster.cli", "check", str(tmp_path / "run")],
                           capture_output=True, text=True, timeout=60, cwd=REPO)
    assert check.returncode == 0, check.stdout
