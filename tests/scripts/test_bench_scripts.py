"""The benchmark scripts run, in their smallest mode, so they cannot rot.

`python scripts/bench_all.py --smoke` runs every script once (our failover
and commit benchmarks, PySyncObj's when it is installed, the scale table with
3 agents and 10 frames) and writes BENCHMARKS.md from their JSON.  Nothing
here asserts a speed: only that each script ran, reported every figure it
promises, and left no process behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import util
from pathlib import Path

import pytest

from tests.scripts.procs import pids_running

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))  # what `python scripts/X.py` does for the script

from scale_sampling import FrameWatch  # noqa: E402

HAVE_PYSYNCOBJ = util.find_spec("pysyncobj") is not None


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """One `bench_all --smoke` run: (its completed process, results dir, report path)."""
    tmp = tmp_path_factory.mktemp("bench")
    results, out = tmp / "results", tmp / "BENCHMARKS.md"
    peers_before = pids_running("pysyncobj_node.py")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "scripts/bench_all.py", "--smoke", "--results", str(results),
                           "--out", str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=280)
    left = (pids_running(str(tmp)) | (pids_running("pysyncobj_node.py") - peers_before))
    return done, results, out, left


def test_bench_all_smoke_runs_every_script_and_writes_the_report(smoke):
    done, results, out, _ = smoke
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    text = out.read_text()
    for heading in ("## Machine", "## Commands", "## Targets", "## Failover", "## Commit latency",
                    "## Scale", "## References measured elsewhere"):
        assert heading in text
    for script in ("bench_restart.py", "bench_commit.py", "bench_scale.py", "bench_pysyncobj.py", "bench_links.py"):
        assert f"python scripts/{script}" in text


def test_smoke_leaves_no_process_running(smoke):
    assert not smoke[3], f"processes left running: {sorted(smoke[3])}"


def test_our_failover_and_commit_figures_are_reported(smoke):
    _, results, _, _ = smoke
    restart = json.loads((results / "restart.json").read_text())
    for sig in ("KILL", "STOP"):
        trials = restart["failover"][sig]["trials"]
        assert len(trials) == 1 and trials[0]["frame"] is not None, trials
    commit = json.loads((results / "commit.json").read_text())["fsync"]["always"]
    assert commit["count"] == 20 and commit["leader_p50"] > 0 and commit["pipelined"] > 0


def test_links_figures_are_reported(smoke):
    _, results, out, _ = smoke
    data = json.loads((results / "links.json").read_text())
    steady = data["steady"]
    assert steady["frames"] > 0 and steady["needless_elections"] >= 0 and steady["messages_delayed"] > 0
    assert steady["commit_latency_ms"]["count"] > 0 and data["floor_ms"] > 2 * data["links"]["delay_ms"]
    assert data["failover"]["to_next_frame_ms"]["n"] == 1
    text = out.read_text()
    assert "## Links like radio" in text and "needless elections in" in text and "python scripts/bench_links.py" in text


def test_bench_scale_reports_every_column_and_draws_the_plot(smoke):
    _, results, _, _ = smoke
    rows = json.loads((results / "scale.json").read_text())["rows"]
    assert [r["agents"] for r in rows] == [3]
    row = rows[0]
    assert not row["collapsed"] and row["frames"] == 10, row
    for key in ("frames_per_s", "interval_p50_ms", "interval_p99_ms", "commit_p50_ms", "commit_p99_ms",
                "elections", "startup_to_first_frame_s", "cpu_pct_mean", "cpu_pct_max", "rss_mib_mean",
                "rss_mib_max", "frames_per_s_summary", "startup_s_summary", "failure_rows"):
        assert row[key] is not None, key
    assert (results / "scale.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pysyncobj_peer_is_measured_when_installed(smoke):
    if not HAVE_PYSYNCOBJ:
        pytest.skip("pysyncobj is not installed (pip install -e '.[bench]'): the peer's harness cannot run")
    _, results, _, _ = smoke
    peer = json.loads((results / "pysyncobj.json").read_text())
    assert peer["version"] == "0.3.17"
    for sig in ("KILL", "STOP"):
        assert len(peer["failover"][sig]["trials"]) == 1
    for key in ("unbatched", "batched"):
        assert peer["commit"][key]["count"] > 0 and "entries_per_s" in peer["commit"][key]["throughput"]


def test_render_only_rewrites_the_report_from_the_results_alone(smoke):
    _, results, out, _ = smoke
    again = out.with_name("again.md")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "scripts/bench_all.py", "--render-only", "--results", str(results),
                    "--out", str(again)], cwd=ROOT, env=env, check=True, capture_output=True, timeout=60)
    assert again.read_text() == out.read_text()


def test_frame_watch_dates_frames_from_whole_lines_only(tmp_path):
    path = tmp_path / "positions.csv"
    watch = FrameWatch(path)
    watch.poll(0.0)  # no file yet
    path.write_bytes(b"frame,agent,x\n0,0,1.0\n0,1,1.0\n1,0,")
    watch.poll(1.0)
    assert watch.seen == [(1.0, 0)]  # frame 1's row is not complete yet
    with open(path, "ab") as f:
        f.write(b"2.0\n1,1,2.0\n2,0,3.0\n2,1,3.0\n3,0,4.0\n3,1,4.0\n")
    watch.poll(1.3)
    assert watch.seen == [(1.0, 0), (1.3, 3)]
    assert watch.intervals_ms() == pytest.approx([100.0, 100.0, 100.0])  # three frames share the gap


def test_scripts_import_nothing_from_tests_and_leave_sys_path_alone():
    """Each script runs as `python scripts/X.py` on the installed project:
    what it needs lives in rafting/ or cluster/ (or beside it, benchlib)."""
    import ast

    offences = []
    for path in sorted((ROOT / "scripts").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offences += [f"{path.name}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in ("tests", "scripts")]
            if (isinstance(node, ast.Attribute) and node.attr == "path"
                    and isinstance(node.value, ast.Name) and node.value.id == "sys"):
                offences.append(f"{path.name}:{node.lineno} touches sys.path")
    assert offences == []
