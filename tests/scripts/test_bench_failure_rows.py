"""scripts/bench_failure_rows.py runs, in its smallest form, so it cannot
rot: six agents, five of them voters; a learner, a follower voter and the
leader killed; it reports each kill's row and leaves no process behind.
Nothing here asserts a speed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.scripts.procs import pids_running

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(450)
def test_bench_failure_rows_reports_each_kill_and_its_row(tmp_path):
    out = tmp_path / "rows.json"
    done = subprocess.run([sys.executable, "scripts/bench_failure_rows.py", "--agents", "6", "--voters", "5",
                           "--learners", "1", "--json", str(out), "--keep", str(tmp_path / "work")], cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    assert [k["what"] for k in result["kills"]] == ["learner", "voter", "leader"], result["kills"]
    assert all(k["delay_ms"] >= 0 and k["row"] for k in result["kills"]), result["kills"]
    assert set(result["unexplained"]) == {"start-up", "framing", "end"} and result["undetected_kills"] == []
    assert "kill of learner 5" in done.stdout
    assert not pids_running(str(tmp_path)), "processes left running"
