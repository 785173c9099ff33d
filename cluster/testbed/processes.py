"""Real agent processes, started one by one, for end-to-end tests and benchmarks.

`Cluster` lays out a run directory (cluster.toml, token, nodes/<id>/) on
free loopback ports, starts `rafting-node` processes through
cluster/supervisor/launch.py, talks to them with the admin RPC, and stops every process
it started by its pid: SIGTERM first, SIGKILL after a deadline, then checks
that none is left.  Waiting is always polling against a deadline, never a
fixed sleep.  What it does to the nodes it records in the run's events.csv
as the supervisor records its own (cluster/supervisor/faults.py, cluster/supervisor/watch.py): a
`kill` is a `simulate failure` (or, SIGCONT, a `simulate recovery`), a fault
a test makes by other means is one it `record`s, and `stop` writes each
process's `exit` row -- so that `rafting-cluster check` tells the test's
faults from a node that crashed or hung (cluster/record/exits.py).

    with Cluster(tmp_path, agents=3) as c:
        c.start()
        leader = c.wait_leader()
        c.wait_until(lambda: all(s["frame"] >= 30 for s in c.statuses()), "frame 30")

The tests' `cluster` fixture (tests/e2e/conftest.py) yields a factory whose
clusters are all stopped at teardown; the benchmarks use `Cluster` directly.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from cluster.ports import free_base_port
from cluster.supervisor.launch import start_node
from cluster.rundir import RunDir
from rafting.addresses import AddressBook
from rafting.net import admin_request_sync
from rafting.net.errors import NetError
from rafting.records import EventLog, read_rows
from rafting.settings import ClusterSettings, FormationSettings, RaftTable, Settings

CLI = [sys.executable, "-m", "cluster.cli"]
REPO = Path(__file__).resolve().parents[2]


def cli(*args, check=True, timeout=120) -> subprocess.CompletedProcess:
    done = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=REPO)
    if check and done.returncode != 0:
        raise AssertionError(f"rafting-cluster {' '.join(map(str, args))} exited {done.returncode}:\n"
                             f"{done.stdout}\n{done.stderr}")
    return done


HOST = "127.0.0.1"
STOP_DEADLINE = 5.0  # s from SIGTERM to SIGKILL
POLL = 0.02  # s between polls


class Timeout(AssertionError):
    """A condition did not hold by its deadline."""


def wait_for(predicate: Callable[[], Any], what: str, timeout: float = 10.0, poll: float = POLL) -> Any:
    """Poll `predicate` until it returns something truthy; return that."""
    deadline = time.monotonic() + timeout
    last_exc: Exception | None = None
    while True:
        try:
            value = predicate()
            if value:
                return value
        except (NetError, OSError) as exc:  # a node still starting, or just killed
            last_exc = exc
        if time.monotonic() >= deadline:
            extra = f" (last error: {last_exc})" if last_exc else ""
            raise Timeout(f"timed out after {timeout:g} s waiting for {what}{extra}")
        time.sleep(poll)


def make_settings(agents: int, base_port: int, cluster: dict | None = None, raft: dict | None = None,
                  formation: dict | None = None) -> Settings:
    return Settings(
        cluster=dataclasses.replace(ClusterSettings(), agents=agents, host=HOST, base_port=base_port,
                                    **(cluster or {})),
        raft=dataclasses.replace(RaftTable(), **(raft or {})),
        formation=dataclasses.replace(FormationSettings(), **(formation or {})),
    ).validate()


class Cluster:
    def __init__(self, path: Path, agents: int = 3, *, cluster: dict | None = None, raft: dict | None = None,
                 formation: dict | None = None, spare_ports: int = 0) -> None:
        self.run = RunDir.create(Path(path))
        base = free_base_port(HOST, agents + spare_ports)
        self.settings = make_settings(agents, base, cluster, raft, formation)
        self.addresses = AddressBook.of(self.settings)
        self.run.config_file.write_text(self.settings.to_toml())
        self.token = self.run.write_token()
        self.procs: dict[int, subprocess.Popen] = {}  # the latest process of each node id
        self._all: list[subprocess.Popen] = []  # every process ever started, for the final sweep
        self._node_of: dict[int, int] = {}  # pid -> node id, of every process ever started
        self.popen_wall: dict[int, float] = {}  # time.time() just before the latest Popen of each id

    # --- processes ------------------------------------------------------------

    @property
    def ids(self) -> list[int]:
        return list(range(self.settings.cluster.agents))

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

    def record(self, kind: str, node_id: int, detail: str) -> None:
        """A row of the run's events.csv, as the supervisor writes its own:
        `record("simulate failure", 2, "disk filled by the test")` for a fault
        the test makes without `kill`."""
        rows = EventLog(self.run.events_file)
        try:
            rows.write(kind, None, node_id, "%s:%d" % self.address(node_id), None, detail)
        finally:
            rows.close()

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

    # --- talking to nodes ------------------------------------------------------

    def address(self, node_id: int) -> tuple[str, int]:
        return self.addresses.address(node_id)

    def request(self, node_id: int, request: dict, timeout: float = 2.0, token: str | None = None) -> dict:
        return admin_request_sync(self.address(node_id), self.settings.cluster.cluster_id,
                                  self.token if token is None else token, request, timeout)

    def status(self, node_id: int, timeout: float = 1.0) -> dict:
        return self.request(node_id, {"op": "status"}, timeout)

    def statuses(self, ids: Iterable[int] | None = None) -> dict[int, dict]:
        """Status of each running node that answers (others are left out)."""
        out = {}
        for i in self.live_ids() if ids is None else ids:
            try:
                out[i] = self.status(i, timeout=0.5)
            except NetError:
                pass
        return out

    def leader(self, ids: Iterable[int] | None = None) -> int | None:
        """The node among `ids` (default: all running) that says it leads, in
        the highest term if two do (a deposed leader may not know it yet)."""
        st = self.statuses(ids)
        leaders = [i for i, s in st.items() if s["role"] == "leader"]
        if not leaders:
            return None
        top = max(leaders, key=lambda i: st[i]["term"])
        return top

    def wait_leader(self, ids: Iterable[int] | None = None, timeout: float = 10.0,
                    exclude: Iterable[int] = ()) -> int:
        ids = list(ids) if ids is not None else None
        skip = set(exclude)
        found = lambda: (lambda i: (i,) if i is not None and i not in skip else None)(self.leader(ids))  # noqa: E731
        return wait_for(found, "a leader", timeout)[0]  # a tuple: node 0 is falsy

    def wait_until(self, predicate: Callable[[], Any], what: str, timeout: float = 10.0) -> Any:
        return wait_for(predicate, what, timeout)

    # --- files -----------------------------------------------------------------

    def node_dir(self, node_id: int) -> Path:
        return self.run.node_dir(node_id)

    def rows(self, node_id: int, name: str) -> list[dict[str, str]]:
        path = self.node_dir(node_id) / name
        return list(read_rows(path)) if path.exists() else []

    def log_text(self, node_id: int) -> str:
        path = self.node_dir(node_id) / "node.log"
        return path.read_text(errors="replace") if path.exists() else ""


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass

