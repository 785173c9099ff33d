"""scripts/bench_supervisor.py runs in its smallest mode (no speed asserted):
the supervisor's loop, over stand-in nodes, finds the leader, follows its
frame, asks it and the others, and the stand-ins are stopped."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(120)
def test_bench_supervisor_watches_stand_ins_and_reports_its_cost():
    done = subprocess.run([sys.executable, "scripts/bench_supervisor.py", "--agents", "12", "--seconds", "2"],
                          capture_output=True, text=True, timeout=110, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    out = json.loads(done.stdout)
    assert out["leader_seen"] == 0 and out["frame_seen"] > 0
    assert out["leader_requests_per_s"] > 0 and out["cpu_s"] > 0
    for key in ("supervisor_cores", "other_requests_per_s", "dials", "loadavg", "wall_s"):
        assert key in out
