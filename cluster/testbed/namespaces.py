"""Helpers for tests that run a cluster in network namespaces: the CLI, a
status query made from inside a node's namespace (where an isolated node can
still be asked), and the guarantee that nothing is left behind."""

from __future__ import annotations

import ctypes
import json
import os
import threading
from pathlib import Path

from cluster.supervisor import netns, netns_reaper
from cluster.rundir import RunDir, alive
from cluster.testbed.processes import cli
from rafting.net import admin_request_sync

UNAVAILABLE = netns.unavailable()
CLONE_NEWNET = 0x40000000


def inside(namespace: str, fn):
    """Run `fn()` in a thread that has entered `namespace` (setns(2) moves
    only the calling thread); its sockets live there."""
    out: dict = {}

    def target() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        fd = os.open(f"/run/netns/{namespace}", os.O_RDONLY)
        try:
            if libc.setns(fd, CLONE_NEWNET) != 0:
                out["error"] = OSError(ctypes.get_errno(), f"setns {namespace}")
                return
        finally:
            os.close(fd)
        try:
            out["value"] = fn()
        except Exception as exc:  # handed back to the caller
            out["error"] = exc

    thread = threading.Thread(target=target)
    thread.start()
    thread.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


class NetnsCluster:
    """`rafting-cluster up --netns --detach`, always brought down again: the
    supervisor, every node and the reaper stopped by pid, and every namespace
    and link of the run's prefix checked gone (removed here if need be)."""

    def __init__(self, path: Path, agents: int = 5, *extra) -> None:
        self.path = path / "run"
        self.args = ["up", "--agents", agents, "--netns", "--detach", "--run-dir", self.path, *extra]
        self.prefix: str | None = None

    def __enter__(self) -> "NetnsCluster":
        try:
            cli(*self.args)
            self.prefix = netns.Network.load(self.path).prefix
        except BaseException:
            self.__exit__()
            raise
        self.run = RunDir.open(self.path)
        self.settings = self.run.settings()
        self.token = self.run.token()
        return self

    def __exit__(self, *exc) -> None:
        run = RunDir(self.path)
        pids = [run.pid(n) for n in run.node_ids()] + [run.supervisor_pid()]
        reaper = _read_pid(self.path / netns.REAPER_PID_FILE)
        try:
            cli("down", "--run-dir", self.path, check=False, timeout=60)
        finally:
            for pid in pids + [reaper]:
                if pid and alive(pid):
                    os.kill(pid, 9)
            if self.prefix is None and (self.path / netns.STATE_FILE).exists():
                self.prefix = json.loads((self.path / netns.STATE_FILE).read_text())["prefix"]
            if self.prefix is not None:
                left = netns.leftovers(self.prefix)
                if left:
                    netns_reaper.cleanup(self.path)
                    if (network := netns.Network.load(self.path)) is not None:
                        network.destroy()
                self.left_behind = left
        if not exc or exc[0] is None:
            stray = [p for p in pids if p and alive(p)]
            assert not stray, f"processes left behind: {stray}"
            assert not getattr(self, "left_behind", []), f"left behind after down: {self.left_behind}"

    def namespace(self, node: int) -> str:
        return f"{self.prefix}-n{node}"

    def address(self, node: int) -> tuple[str, int]:
        return self.run.address(node, self.settings)

    def status(self, node: int, timeout: float = 1.0) -> dict:
        """Asked over the network, from the root namespace (as the CLI does)."""
        return admin_request_sync(self.address(node), self.settings.cluster.cluster_id, self.token,
                                  {"op": "status"}, timeout=timeout)

    def status_inside(self, node: int, timeout: float = 1.0) -> dict:
        """Asked from inside the node's own namespace: reaches it even cut off."""
        return inside(self.namespace(node), lambda: self.status(node, timeout))

    def statuses(self) -> dict[int, dict]:
        out = {}
        for node in self.run.node_ids():
            try:
                out[node] = self.status(node, timeout=0.5)
            except Exception:
                pass
        return out

    def leader(self, exclude=()) -> dict | None:
        leaders = [s for n, s in self.statuses().items() if s.get("role") == "leader" and n not in exclude]
        return max(leaders, key=lambda s: s["term"]) if leaders else None


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None
