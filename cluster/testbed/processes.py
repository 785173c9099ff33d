"""Real agent processes, started one by one, for end-to-end tests and benchmarks.

`Cluster` is a `Testbed` (base.py: the run directory on free loopback
ports, the admin RPC, the files) whose nodes are `rafting-node` processes
started through cluster/supervisor/launch.py; it stops every process it
started by its pid: SIGTERM first, SIGKILL after a deadline, then checks
that none is left.  What it does to the nodes it records in the run's
events.csv as the supervisor records its own (cluster/supervisor/faults.py,
cluster/supervisor/watch.py): a `kill` is a `simulate failure` (or,
SIGCONT, a `simulate recovery`), a fault a test makes by other means is
one it `record`s, and `stop` writes each process's `exit` row -- so that
`rafting-cluster check` tells the test's faults from a node that crashed
or hung (cluster/record/exits.py).

    with Cluster(tmp_path, agents=3) as c:
        c.start()
        leader = c.wait_leader()
        c.wait_until(lambda: all(s["frame"] >= 30 for s in c.statuses()), "frame 30")

The tests' `cluster` fixture (tests/e2e/conftest.py) yields a factory whose
clusters are all stopped at teardown; the benchmarks use `Cluster` directly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterable

from cluster.supervisor.launch import start_node
from cluster.testbed.base import HOST, POLL, Testbed, Timeout, make_settings, wait_for

__all__ = ["CLI", "HOST", "POLL", "REPO", "STOP_DEADLINE", "Cluster", "Timeout", "cli", "make_settings", "wait_for"]

CLI = [sys.executable, "-m", "cluster.cli"]
REPO = Path(__file__).resolve().parents[2]


def cli(*args, check=True, timeout=120) -> subprocess.CompletedProcess:
    done = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=REPO)
    if check and done.returncode != 0:
        raise AssertionError(f"rafting-cluster {' '.join(map(str, args))} exited {done.returncode}:\n"
                             f"{done.stdout}\n{done.stderr}")
    return done


STOP_DEADLINE = 5.0  # s from SIGTERM to SIGKILL


class Cluster(Testbed):
    def __init__(self, path: Path, agents: int = 3, **settings: Any) -> None:
        """`settings`: Testbed's (cluster, raft, formation, links, spare_ports)."""
        super().__init__(path, agents, **settings)
        self.procs: dict[int, subprocess.Popen] = {}  # the latest process of each node id
        self._all: list[subprocess.Popen] = []  # every process ever started, for the final sweep
        self._node_of: dict[int, int] = {}  # pid -> node id, of every process ever started
        self.popen_wall: dict[int, float] = {}  # time.time() just before the latest Popen of each id

    # --- processes ------------------------------------------------------------

    def start(self, ids: Iterable[int] | None = None) -> None:
        for i in self.ids if ids is None else ids:
            self.start_node(i)

    def start_node(self, node_id: int, join: bool = False, extra: Iterable[str] = ()) -> subprocess.Popen:
        """Start node `node_id` (`extra`: more rafting-node options)."""
        old = self.procs.get(node_id)
        assert old is None or old.poll() is not None, f"node {node_id} is still running (pid {old.pid})"
        self.popen_wall[node_id] = time.time()
        return self.adopt(node_id, start_node(self.run, node_id, join, extra=tuple(extra)))

    def adopt(self, node_id: int, proc: subprocess.Popen) -> subprocess.Popen:
        """Take `proc`, node `node_id` started some other way (a test's own
        limits, say), as one of this cluster's: stopped, reaped and
        recorded like the rest."""
        self.procs[node_id] = proc
        self._all.append(proc)
        self._node_of[proc.pid] = node_id
        return proc

    def pid(self, node_id: int) -> int:
        return self.procs[node_id].pid

    def running(self, node_id: int) -> bool:
        proc = self.procs.get(node_id)
        return proc is not None and proc.poll() is None

    def live_ids(self) -> list[int]:
        return [i for i in self.procs if self.running(i)]

    def kill(self, node_id: int, sig: int = signal.SIGKILL) -> None:
        """Send `sig` to the node: a fault of the test's, recorded first."""
        name = signal.Signals(sig).name
        self.record("simulate recovery" if sig == signal.SIGCONT else "simulate failure", node_id, name)
        os.kill(self.pid(node_id), sig)

    def wait_exit(self, node_id: int, timeout: float = STOP_DEADLINE) -> int:
        try:
            return self.procs[node_id].wait(timeout)
        except subprocess.TimeoutExpired:
            raise Timeout(f"node {node_id} (pid {self.pid(node_id)}) still running after {timeout:g} s") from None

    def stop(self, deadline: float = STOP_DEADLINE) -> list[int]:
        """SIGTERM every process still running, SIGKILL those left after
        `deadline`, reap all.  Returns the pids that needed SIGKILL; raises
        if any process is still there afterwards."""
        running = [p for p in self._all if p.poll() is None]
        for p in running:
            _signal(p.pid, signal.SIGCONT)  # a paused node cannot stop (the supervisor does the same)
            _signal(p.pid, signal.SIGTERM)
        end = time.monotonic() + deadline
        killed = []
        for p in running:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal(p.pid, signal.SIGKILL)
                killed.append(p.pid)
                p.wait(5.0)
            if p.returncode is not None:  # as cluster/supervisor/watch.py words it
                code = p.returncode
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
                self.record("exit", self._node_of[p.pid], f"{how} (stopped by the test)")
        left = [p.pid for p in self._all if p.poll() is None]
        assert not left, f"processes left running: {left}"
        return killed

    def __enter__(self) -> "Cluster":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass

