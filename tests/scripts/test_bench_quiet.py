"""bench_quiet.py in its smallest run: it counts elections in a fault-free
run while a burner spins a core, reports every figure it promises, and
leaves neither the agents nor the burner behind.  No speed is asserted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.scripts.procs import pids_running

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))  # what `python scripts/X.py` does for the script

from bench_quiet import BURN  # noqa: E402
from benchlib import raft_overrides  # noqa: E402


def test_bench_quiet_reports_its_figures_and_stops_what_it_started(tmp_path):
    before = pids_running(BURN) | pids_running("bench-quiet-")
    out = tmp_path / "quiet.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "scripts/bench_quiet.py", "--seconds", "3", "--burners", "1",
                           "--raft", "heartbeat_ms=20", "election_min_ms=60", "--json", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    figures = json.loads(out.read_text())
    assert figures["raft"] == {"heartbeat_ms": 20.0, "election_min_ms": 60.0} and figures["burners"] == 1
    assert figures["needless_elections"] >= 0 and figures["frames"] > 0 and figures["seconds"] >= 3
    assert set(figures["load_1min"]) == {"min", "mean", "max"}
    assert not (pids_running(BURN) | pids_running("bench-quiet-")) - before


def test_raft_overrides_take_each_field_as_its_type_and_refuse_the_rest():
    assert raft_overrides(["heartbeat_ms=20", "adaptive_timeout=false", "detector_window=50"]) == {
        "heartbeat_ms": 20.0, "adaptive_timeout": False, "detector_window": 50}
    for bad in ("heartbeat=20", "heartbeat_ms", "adaptive_timeout=maybe", "detector_window=5.5"):
        with pytest.raises(SystemExit):
            raft_overrides([bad])
