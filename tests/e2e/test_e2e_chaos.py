"""Real-process chaos: seeded kills, pauses, restarts and hand-overs over a
running cluster (`rafting-cluster chaos`), then the run's safety and
consistency verdict (`rafting-cluster check`).  A short run is in the default
test run; `--soak` adds a long one."""

from __future__ import annotations

import pytest

from tests.e2e.test_e2e_cluster import Up, cli


def chaos_then_check(tmp_path, agents: int, seconds: float, seed: int) -> None:
    with Up(tmp_path, agents) as up:
        done = cli("chaos", "--seed", seed, "--duration", seconds, "--rate", 2, "--run-dir", up.run,
                   timeout=seconds + 60)
        assert done.stdout.count("chaos:") >= seconds  # it did inject faults
        print(f"seed {seed}, {seconds:g} s: {done.stdout.splitlines()[-1]}")  # how many, and how many skipped
    verdict = cli("check", up.run, check=False)
    assert verdict.returncode == 0, verdict.stdout
    assert "PASS" in verdict.stdout


@pytest.mark.timeout(120)
def test_chaos_over_five_real_processes_leaves_a_safe_consistent_run(tmp_path):
    chaos_then_check(tmp_path, agents=5, seconds=8, seed=1)


@pytest.mark.soak
@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_soak_chaos_for_minutes(tmp_path, seed):
    chaos_then_check(tmp_path, agents=5, seconds=180, seed=seed)
