"""The README's commands, run as written (by bash, through `rafting-cluster`
and `rafting-node` shims that run this checkout's code), in a fresh
directory -- and what each says and exits with.

Two liberties, both forced by the house rules: `up` and `rafting-node` get
`--base-port P` (a free port below the ephemeral range, not 4321), and a
verb that runs until Ctrl-C (`up` in the foreground, `status --watch`,
`logs -f`) is sent SIGINT after a while and must exit 130.  The set-up lines
(pip, pytest) and scripts/simulate.py are not run here (tests/sim covers the
simulator).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cluster.ports import free_base_port
from cluster.rundir import alive

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
HOST = "127.0.0.1"


def sh_blocks() -> list[str]:
    return re.findall(r"```sh\n(.*?)```", README, re.S)


def commands(prefix: str = "rafting-cluster ") -> list[str]:
    return [line for block in sh_blocks() for line in block.splitlines() if line.startswith(prefix)]


@pytest.fixture(scope="module")
def shell(tmp_path_factory):
    """A directory to run README lines in, with shims for the two programs on PATH."""
    home = tmp_path_factory.mktemp("readme")
    bin_dir = home / "bin"
    bin_dir.mkdir()
    for name, module in (("rafting-cluster", "cluster.cli"), ("rafting-node", "rafting.node_cli")):
        shim = bin_dir / name
        shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m {module} "$@"\n')
        shim.chmod(0o755)
    (home / "scripts").symlink_to(REPO / "scripts")
    (home / "scenarios").symlink_to(REPO / "scenarios")
    env = os.environ | {"PATH": f"{bin_dir}:{os.environ['PATH']}", "PYTHONPATH": str(REPO)}
    started: list[int] = []
    yield home, env, started
    for run in (home / "runs").glob("*/cluster.toml"):  # whatever a failed test left running
        subprocess.run([sys.executable, "-m", "cluster.cli", "down", "--run-dir", run.parent], env=env,
                       capture_output=True, timeout=120)
    for pid in started:  # by pid
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


def with_port(line: str, base: int) -> str:
    code, sep, comment = line.partition("#")
    return f"{code.rstrip()} --base-port {base}  {sep}{comment}"


def run_line(shell, line: str, timeout: float = 120) -> subprocess.CompletedProcess:
    home, env, _ = shell
    return subprocess.run(["bash", "-c", line], cwd=home, env=env, capture_output=True, text=True, timeout=timeout)


def interrupted(shell, line: str, after: float, ready=None) -> tuple[int, str]:
    """Run `line`, send SIGINT after `after` seconds (or once `ready(output so far)`), return (exit, output)."""
    home, env, started = shell
    out_path = home / f"out-{time.monotonic_ns()}.txt"
    with open(out_path, "w") as out:
        proc = subprocess.Popen(["bash", "-c", f"exec {line.split('#')[0]}"], cwd=home, env=env, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    started.append(proc.pid)
    deadline = time.monotonic() + after
    while time.monotonic() < deadline and proc.poll() is None:
        if ready and ready(out_path.read_text()):
            break
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    code = proc.wait(timeout=60)
    return code, out_path.read_text()


def expected_exit(line: str) -> int:
    return 1 if "exit 1" in line.partition("#")[2] else 0


def latest(home: Path) -> Path:
    return (home / "runs" / "latest").resolve()


@pytest.mark.timeout(240)
def test_quick_start_in_the_foreground(shell):
    home = shell[0]
    first, frames = commands()[:2]
    assert first.startswith("rafting-cluster up --agents 5 ") and "--frames 50" in frames
    code, out = interrupted(shell, with_port(first, free_base_port(HOST, 5)), 60,
                            ready=lambda text: re.search(r"leader \d", text))
    assert code == 130, out  # Ctrl-C stops it: interrupted, the report written all the same
    assert (latest(home) / "summary.json").is_file() and not (latest(home) / "supervisor.pid").exists()
    done = run_line(shell, with_port(frames, free_base_port(HOST, 5)))
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((latest(home) / "summary.json").read_text())
    assert summary["last_frame"] >= 50 and summary["run"] == str(latest(home))
    assert "None" not in done.stdout and "run directory" in done.stdout


@pytest.mark.timeout(600)
def test_from_any_other_shell_while_it_runs(shell):
    """The README's block of verbs, in its order, against one cluster."""
    home = shell[0]
    lines = [c for c in commands() if c not in commands()[:2] and "runs/manual" not in c
             and not c.startswith("rafting-cluster run ")]
    assert lines[0].startswith("rafting-cluster up --agents 5 --detach")
    done = run_line(shell, with_port(lines[0], free_base_port(HOST, 8)))
    assert done.returncode == 0 and "cluster up: 5 agents" in done.stdout, done.stderr
    run = latest(home)
    shell[2].extend(int((run / "nodes" / str(n) / "pid").read_text()) for n in range(5))
    try:
        for line in lines[1:]:
            command = line.partition("#")[0].strip()
            if command in ("rafting-cluster status --watch", "rafting-cluster logs -f"):
                enough = ((lambda t: t.count("rafting-cluster status --run-dir") >= 2) if "watch" in command else
                          (lambda t: "supervisor |" in t and "node 0 " in t))
                code, out = interrupted(shell, line, 60, ready=enough)
                assert code == 130, out
                if "watch" in command:
                    assert out.count("rafting-cluster status --run-dir") >= 2  # refreshed, not printed once
                    assert "nodes answered within 0.5 s" in out
                else:
                    assert re.search(r"^node 0 +\| \d{4}-\d\d-\d\d ", out, re.M)
                    assert re.search(r"^supervisor +\| \d{4}-", out, re.M)
                continue
            done = run_line(shell, line, timeout=600 if "plot" in line else 120)  # a long run draws slowly
            assert done.returncode == expected_exit(line), f"{line}\n{done.stdout}\n{done.stderr}"
            _check_output(command, done, run)
    finally:
        run_line(shell, "rafting-cluster down")
    for n in run.joinpath("nodes").iterdir():
        pid = int((n / "pid").read_text())
        assert not alive(pid), f"node {n.name} outlived down"


def _check_output(command: str, done: subprocess.CompletedProcess, run: Path) -> None:
    out, err = done.stdout, done.stderr
    if command == "rafting-cluster status":
        assert "age_ms" in out and "nodes answered within 0.5 s" in out
    elif command == "rafting-cluster status --json":
        rows = json.loads(out)
        assert len(rows) == 5 and all(r["state"] == "running" and isinstance(r["age_ms"], int) for r in rows)
    elif command == "rafting-cluster logs 2":
        assert out and all(line.startswith("node 2 ") for line in out.splitlines())
    elif command == "rafting-cluster kill 2":
        assert "node 2" in out and "is gone: killed by SIGKILL" in out
    elif command == "rafting-cluster restart 2":
        assert "restarted 2" in out and "it answers" in out
    elif command == "rafting-cluster pause 3":
        assert "paused 3" in out and "it is stopped" in out
        status = subprocess.run([sys.executable, "-m", "cluster.cli", "status", "--run-dir", run],
                                capture_output=True, text=True, timeout=60)
        row = next(line for line in status.stdout.splitlines() if line.split()[:1] == ["3"])
        assert "stopped" in row and "stopped (SIGSTOP): no answer within 0.5 s" in row
    elif command == "rafting-cluster transfer 3" and done.returncode == 1:
        assert "paused" in err and out == ""
        assert not any(r.get("type") == "transfer" for r in _events(run))  # nothing happened, nothing recorded
    elif command == "rafting-cluster transfer 3":
        assert "leadership moved to 3" in out
    elif command == "rafting-cluster join":
        assert "node 5 joined the cluster as a learner (the voting set is full), and the formation" in out
    elif command == "rafting-cluster leave 4":
        assert "node 4 left" in out
        status = subprocess.run([sys.executable, "-m", "cluster.cli", "status", "--run-dir", run],
                                capture_output=True, text=True, timeout=60)
        assert re.search(r"^ +4 .* left +.*left the cluster$", status.stdout, re.M), status.stdout
        assert "5/5 nodes answered" in status.stdout and "1 left the cluster" in status.stdout
    elif command == "rafting-cluster restart 4":
        assert "left the cluster" in err and "join" in err
    elif command.startswith("rafting-cluster chaos"):
        assert "fault(s) injected, 0 did not happen" in out
    elif command == "rafting-cluster down":
        assert "cluster down" in out
    elif command == "rafting-cluster events --json":
        rows = json.loads(out)
        assert rows and {"time_s", "wall_time"} <= set(rows[0])
    elif command.startswith("rafting-cluster plot"):
        assert "formation.gif" in out and (run / "figures" / "formation.gif").stat().st_size < 2_000_000
    elif command == "rafting-cluster check":
        assert "PASS" in out
    elif command == "rafting-cluster check --json":
        assert json.loads(out)["ok"] is True
    elif command == "rafting-cluster summary":
        assert "None" not in out and "frames" in out


def _events(run: Path) -> list[dict]:
    import csv

    rows = []
    for path in [run / "events.csv", *run.glob("nodes/*/events.csv")]:
        with open(path) as f:
            rows += list(csv.DictReader(f))
    return rows


@pytest.mark.timeout(240)
def test_one_node_by_hand_and_its_inspection(shell):
    home = shell[0]
    block = next(b for b in sh_blocks() if "rafting-node" in b)
    base = free_base_port(HOST, 5)
    script = block.replace("--token-file runs/manual/token", f"--token-file runs/manual/token --base-port {base}")
    # Give the nodes time to elect a leader and run some frames before the status line.
    script = script.replace("# ... kill -9", "sleep 4  # ... kill -9")
    done = run_line(shell, "set -e\n" + script, timeout=180)
    assert done.returncode == 0, done.stdout + done.stderr
    assert re.search(r"^ +\d +127\.0\.0\.1:\d+ +\d+ +running +leader", done.stdout, re.M), done.stdout
    assert "5/5 nodes answered" in done.stdout and "PASS" in done.stdout
    for n in range(5):
        assert not alive(int((home / "runs" / "manual" / "nodes" / str(n) / "pid").read_text()))


@pytest.mark.timeout(300)
def test_the_chaos_scripts(shell):
    home = shell[0]
    lines = commands("scripts/")
    assert [line.split()[0] for line in lines] == ["scripts/kill_leader.sh", "scripts/flap_follower.sh",
                                                   "scripts/pause_leader.sh"]
    up = run_line(shell, f"rafting-cluster up --agents 5 --detach --base-port {free_base_port(HOST, 6)}")
    assert up.returncode == 0, up.stderr
    try:
        for line in lines:
            done = run_line(shell, line.replace(" 5 ", " 2 "), timeout=120)  # flap twice, not five times
            assert done.returncode == 0, f"{line}\n{done.stdout}\n{done.stderr}"
    finally:
        run_line(shell, "rafting-cluster down")
    assert not (latest(home) / "supervisor.pid").exists()
