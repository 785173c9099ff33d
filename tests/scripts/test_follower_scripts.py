"""scripts/bench_follower.py and scripts/profile_follower.py run, in their
smallest mode, report every figure they promise, and leave no process
behind.  Nothing here asserts a speed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.scripts.procs import pids_running

ROOT = Path(__file__).resolve().parents[2]


def _run(*argv: str, timeout: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return json.loads(done.stdout)


def test_bench_follower_measures_a_learners_cpu_per_frame_and_stops_its_nodes(tmp_path):
    out = tmp_path / "bench"
    result = _run("scripts/bench_follower.py", "--agents", "6", "--voters", "3", "--learners", "1", "--seconds", "2",
                  "--warmup-frames", "3", "--status-every", "0.5", "--out", str(out), timeout=170)
    assert result["learners_started"] == [5] and result["frames_in_window"] > 0
    assert result["learner_cpu_ms_per_frame"]["5"] > 0 and result["learner_cpu_ms_per_frame_median"] > 0
    assert set(result["voter_cpu_ms_per_frame"]) == {"0", "1", "2"}
    assert (out / "nodes" / "5" / "positions.csv").is_file()
    assert pids_running(str(out)) == set()


def test_profile_follower_times_the_learners_part_of_each_frame(tmp_path):
    result = _run("scripts/profile_follower.py", "--agents", "10", "--frames", "5", "--cprofile",
                  str(tmp_path / "p.prof"), timeout=120)
    assert result["frames_timed"] == 5 and result["learner_cpu_ms_per_frame"] > 0
    assert result["learner_cpu_ms_per_frame_median"] > 0 and (tmp_path / "p.prof").stat().st_size > 0


def test_bench_raft_rows_times_a_written_and_a_held_row():
    result = _run("scripts/bench_raft_rows.py", "--rows", "200", timeout=60)
    assert result["written_row_cpu_us"] > 0 and result["held_row_cpu_us"] > 0 and result["burst_per_s_per_type"] > 0
