"""Who hears whom in a running cluster, shown by who elects and who commits.

`Running` is a cluster of either mode -- loopback (`up`) or `--netns` --
driven through the CLI, whose nodes are asked for their status where a
partition never reaches: a loopback node's admin port (the transport's block
drops Raft traffic only), a `--netns` node from inside its own namespace.

`hears_exactly(c, groups)` holds when the groups a verb printed are exactly
who hears whom: the group with a majority of the voters has a leader all its
running members follow, and they commit past a mark; every other group
commits nothing while the majority commits more (§5.3: an entry commits
only with a majority, and a follower learns the commit index from a leader
it hears).
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

from cluster.rundir import RunDir, alive
from cluster.testbed.namespaces import NetnsCluster
from cluster.testbed.processes import cli, wait_for
from rafting.net import admin_request_sync
from tests.e2e.test_e2e_cluster import Up

AHEAD = 10
"""Entries the majority commits past a mark (about a second of frames) while
the others must stay where they are."""


class Running:
    """A cluster of `mode` ("loopback" or "netns"), always brought down."""

    def __init__(self, mode: str, tmp_path: Path, agents: int) -> None:
        self.mode = mode
        self._up = Up(tmp_path, agents) if mode == "loopback" else NetnsCluster(tmp_path, agents)

    def __enter__(self) -> "Running":
        self._up.__enter__()
        self.path = self._up.run if self.mode == "loopback" else self._up.path
        self.run = RunDir.open(self.path)
        self.settings = self.run.settings()
        self.token = self.run.token()
        return self

    def __exit__(self, *exc) -> None:
        self._up.__exit__(*exc)

    def cli(self, *args, check: bool = True):
        return cli(*args, "--run-dir", self.path, check=check)

    @property
    def ids(self) -> list[int]:
        return self.run.node_ids()

    def pids(self) -> list[int]:
        return [p for p in (self.run.pid(n) for n in self.ids) if p]

    def supervisor_pid(self) -> int | None:
        return self.run.supervisor_pid()

    def status(self, node: int, timeout: float = 0.5) -> dict:
        if self.mode == "netns":
            return self._up.status_inside(node, timeout)
        return admin_request_sync(self.run.address(node, self.settings), self.settings.cluster.cluster_id,
                                  self.token, {"op": "status"}, timeout=timeout)

    def statuses(self, nodes) -> dict[int, dict]:
        out = {}
        for node in nodes:
            try:
                out[node] = self.status(node)
            except Exception:  # noqa: BLE001 - killed, paused, starting: not in the answer
                pass
        return out

    def leader(self) -> dict | None:
        leaders = [s for s in self.statuses(self.ids).values() if s.get("role") == "leader"]
        return max(leaders, key=lambda s: s["term"]) if leaders else None


def printed_groups(text: str) -> list[list[int]]:
    """The groups a partition, isolate or heal printed: `[0, 1] | [2, 3, 4]`."""
    return [[int(x) for x in g.replace(",", " ").split()] for g in re.findall(r"\[([\d, ]+)\]", text)]


def hears_exactly(c: Running, groups: list[list[int]], away=(), timeout: float = 30.0) -> dict:
    """Check that `groups` is who hears whom (see the module's docstring);
    `away` are nodes that cannot be asked (paused).  Returns the majority's
    leader's status."""
    voters = len(c.ids)
    majority = [g for g in groups if 2 * len(g) > voters]
    assert len(majority) == 1, f"no group holds a majority of {voters}: {groups}"
    big = [n for n in majority[0] if n not in away]
    others = [n for g in groups if g is not majority[0] for n in g if n not in away]

    def led():
        st = c.statuses(big)
        leaders = [s for s in st.values() if s.get("role") == "leader"]
        if len(st) < len(big) or not leaders:
            return None
        lead = max(leaders, key=lambda s: s["term"])
        return lead if all(s.get("leader") == lead["id"] and s["term"] == lead["term"] for s in st.values()) else None

    lead = wait_for(led, f"a leader that all of {big} follow", timeout=timeout)

    def commits(mark):
        return lambda: (st := c.statuses(big)) and len(st) == len(big) and \
            all(s.get("commit", -1) >= mark for s in st.values())

    mark = lead["commit"] + AHEAD
    wait_for(commits(mark), f"{big} to commit {mark}", timeout=timeout)
    frozen = {n: s["commit"] for n, s in c.statuses(others).items()}
    assert set(frozen) == set(others), f"nodes {sorted(set(others) - set(frozen))} do not answer"
    wait_for(commits(mark + AHEAD), f"{big} to commit {mark + AHEAD}", timeout=timeout)
    now = {n: s["commit"] for n, s in c.statuses(others).items()}
    assert now == frozen and all(v < mark for v in now.values()), \
        f"cut off from {big}, yet {others} committed: {frozen} -> {now} (majority past {mark + AHEAD})"
    return lead


def heal_and_time_it(c: Running) -> tuple[str, float, float]:
    """`heal`, then wait for every node to commit what the leader had
    committed when heal answered.  Returns heal's output and the seconds
    until then from heal's start (the CLI's own start-up included) and from
    its answer."""
    began = time.monotonic()
    out = c.cli("heal").stdout
    answered = time.monotonic()
    mark = max(s["commit"] for s in c.statuses(c.ids).values())
    wait_for(lambda: (st := c.statuses(c.ids)) and len(st) == len(c.ids)
             and all(s["commit"] >= mark for s in st.values()), f"every node to commit {mark}", timeout=30)
    done = time.monotonic()
    return out, done - began, done - answered


def kill_supervisor_and_wait(c: Running, timeout: float) -> list[int]:
    """SIGKILL the supervisor; the node pids still alive after `timeout`."""
    pids = c.pids()
    os.kill(c.supervisor_pid(), signal.SIGKILL)
    deadline = time.monotonic() + timeout
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if alive(p)]
