"""scripts/bench_failure_rows.py runs, in its smallest form, so it cannot
rot: three agents, one follower killed; it reports the kill's row and
leaves no process behind.  Nothing here asserts a speed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.scripts.procs import pids_running

ROOT = Path(__file__).resolve().parents[2]


def test_bench_failure_rows_reports_the_kill_and_its_row(tmp_path):
    out = tmp_path / "rows.json"
    done = subprocess.run([sys.executable, "scripts/bench_failure_rows.py", "--agents", "3", "--voters", "3",
                           "--frames", "30", "--kill", "follower@15", "--json", str(out), "--keep",
                           str(tmp_path / "work")], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    (kill,) = result["kills"]
    assert kill["frame"] == 15 and kill["delay_ms"] is not None and kill["by"] is not None, kill
    assert set(result["unexplained"]) == {"start-up", "framing", "end"}
    assert "kill of node" in done.stdout
    assert not pids_running(str(tmp_path)), "processes left running"
