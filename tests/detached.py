"""`rafting-cluster up --detach` in a run directory of a test's own, always
brought down again -- and every pid it started checked gone (the e2e
cluster tests and the web view's)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

from cluster.ports import free_base_port
from cluster.rundir import alive
from cluster.testbed.processes import cli

HOST = "127.0.0.1"


class Detached:
    def __init__(self, path: Path, agents: int, *extra) -> None:
        self.run = path / "run"
        self.base = free_base_port(HOST, agents + 4)
        self.agents = agents
        self.extra = list(extra)
        self.printed = ""  # what `up` printed

    def start(self) -> "Detached":
        try:
            self.printed = cli("up", "--agents", self.agents, "--base-port", self.base, "--run-dir", self.run,
                               "--detach", *self.extra).stdout
        except BaseException:  # `up` failed (no leader in time, say): its processes still go
            self.stop()
            raise
        return self

    def stop(self) -> None:
        pids = self.pids()
        sup = read_pid(self.run / "supervisor.pid")
        cli("down", "--run-dir", self.run, check=False)
        for pid in pids + [p for p in [sup] if p]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        assert not [p for p in pids if alive(p)], "a node outlived `down`"

    def pids(self) -> list[int]:
        return [p for p in (read_pid(d / "pid") for d in (self.run / "nodes").glob("*")) if p]

    def __enter__(self) -> "Detached":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text())
    except (OSError, ValueError):
        return None
