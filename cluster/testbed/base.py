"""What every cluster a program drives by hand shares, however its nodes run.

`Testbed` lays out a run directory (cluster.toml, token, nodes/<id>/) on
free loopback ports, talks to the nodes with the admin RPC, reads what they
wrote, and records the faults it makes in the run's events.csv as the
supervisor records its own (cluster/supervisor/faults.py,
cluster/supervisor/watch.py).  How the nodes run is the subclass's:
`Cluster` (processes.py) starts `rafting-node` processes,
`InProcessCluster` (inprocess.py) runs them on one event loop in the
caller's process.  Waiting is always polling against a deadline, never a
fixed sleep.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from cluster.ports import free_base_port
from cluster.rundir import RunDir
from rafting.addresses import AddressBook
from rafting.net import admin_request_sync
from rafting.net.errors import NetError
from rafting.records import EventLog, read_rows
from rafting.net.link_model import LinkSettings
from rafting.settings import ClusterSettings, FormationSettings, RaftTable, Settings

HOST = "127.0.0.1"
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
                  formation: dict | None = None, links: dict | None = None) -> Settings:
    return Settings(
        cluster=dataclasses.replace(ClusterSettings(), agents=agents, host=HOST, base_port=base_port,
                                    **(cluster or {})),
        raft=dataclasses.replace(RaftTable(), **(raft or {})),
        links=dataclasses.replace(LinkSettings(), **(links or {})),
        formation=dataclasses.replace(FormationSettings(), **(formation or {})),
    ).validate()


class Testbed:
    """A run directory and its nodes' admin RPC; see the module docstring."""

    def __init__(self, path: Path, agents: int = 3, *, cluster: dict | None = None, raft: dict | None = None,
                 formation: dict | None = None, links: dict | None = None, spare_ports: int = 0) -> None:
        self.run = RunDir.create(Path(path))
        base = free_base_port(HOST, agents + spare_ports)
        self.settings = make_settings(agents, base, cluster, raft, formation, links)
        self.addresses = AddressBook.of(self.settings)
        self.run.config_file.write_text(self.settings.to_toml())
        self.token = self.run.write_token()

    @property
    def ids(self) -> list[int]:
        return list(range(self.settings.cluster.agents))

    def live_ids(self) -> list[int]:
        """The nodes running now."""
        raise NotImplementedError

    def record(self, kind: str, node_id: int, detail: str) -> None:
        """A row of the run's events.csv, as the supervisor writes its own:
        `record("simulate failure", 2, "disk filled by the test")` for a fault
        the test makes by other means."""
        rows = EventLog(self.run.events_file)
        try:
            rows.write(kind, None, node_id, "%s:%d" % self.address(node_id), None, detail)
        finally:
            rows.close()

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
        return max(leaders, key=lambda i: st[i]["term"])

    def wait_leader(self, ids: Iterable[int] | None = None, timeout: float = 10.0,
                    exclude: Iterable[int] = ()) -> int:
        ids = list(ids) if ids is not None else None
        skip = set(exclude)
        found = lambda: (lambda i: (i,) if i is not None and i not in skip else None)(self.leader(ids))  # noqa: E731
        return wait_for(found, "a leader", timeout)[0]  # a tuple: node 0 is falsy

    def wait_heard_by_leader(self, agents: int, timeout: float = 10.0) -> int:
        """Wait until the leader has heard from every one of nodes 0..agents-1
        (its status's `progress`); return the leader then."""
        def heard_all() -> bool:
            now = self.leader()  # an election under load may have moved it
            progress = self.status(now, timeout=2.0).get("progress", {}) if now is not None else {}
            return all(progress.get(str(n), 0) > 0 for n in range(agents) if n != now)

        self.wait_until(heard_all, "the leader has heard from every node", timeout=timeout)
        return self.wait_leader(timeout=timeout)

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


@contextlib.contextmanager
def made_clusters(kind: Callable[..., Any], where: Path):
    """A factory of clusters of `kind` (Cluster, InProcessCluster), each in
    its own subdirectory of `where` and not started yet; when the block ends
    every one is stopped, and any that left something running fails it."""
    made: list[Any] = []

    def make(agents: int = 3, **kwargs):
        c = kind(where / f"run{len(made)}", agents, **kwargs)
        made.append(c)
        return c

    try:
        yield make
    finally:
        errors = []
        for c in made:
            try:
                c.stop()
            except AssertionError as exc:
                errors.append(str(exc))
        assert not errors, errors
