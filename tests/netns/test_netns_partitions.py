"""Agents on separate "hosts" (network namespaces joined by veth links), and
network faults that are facts of the network: a link taken down, links moved
onto separate bridges.  Raft's answers are the paper's: §5.2 a new leader in
the majority; thesis §6.2 (check quorum) the old leader steps down when it
cannot hear a quorum; §5.3 nothing commits in the minority, and the minority
catches up after the heal; §6 a node joining from a new host is reached at
the address its configuration entry carries.

Needs root (CAP_NET_ADMIN); skipped with the reason otherwise.  The three
tests share one 5-agent cluster (one `up --netns`, about 20 s of their
budget), which is brought down -- and checked to leave no namespace, link or
process -- even when a test fails."""

from __future__ import annotations

import json
import time

import pytest

from cluster.record import check
from cluster.rundir import RunDir
from cluster.testbed.processes import wait_for
from cluster.testbed.namespaces import UNAVAILABLE, NetnsCluster
from cluster.testbed.processes import cli
from rafting.addresses import AddressBook

pytestmark = pytest.mark.skipif(UNAVAILABLE is not None, reason=f"network namespaces: {UNAVAILABLE}")


@pytest.fixture(scope="module")
def five(tmp_path_factory):
    with NetnsCluster(tmp_path_factory.mktemp("netns")) as c:
        yield c
    run = RunDir(c.path)
    verdicts = check.check(run)
    assert check.passed(verdicts), "\n".join(v.line for v in verdicts)


def committed_beyond(c: NetnsCluster, nodes, index: int) -> bool:
    st = c.statuses()
    return all(st.get(n, {}).get("commit", -1) >= index for n in nodes)


def test_status_shows_each_agents_own_address_and_no_loopback(five):
    rows = json.loads(cli("status", "--json", "--run-dir", five.path).stdout)
    addresses = [r["address"] for r in rows]
    assert len(set(addresses)) == 5 and all(a.startswith("198.1") for a in addresses), addresses
    assert not any(a.startswith("127.") for a in addresses)
    assert sum(r.get("role") == "leader" for r in rows) == 1


def test_isolated_leader_is_replaced_steps_down_commits_nothing_and_catches_up(five):
    c = five
    old = wait_for(c.leader, "a leader", timeout=30)
    lid, term = old["id"], old["term"]
    out = cli("isolate", lid, "--run-dir", c.path).stdout
    assert "network: link" in out and "down" in out, out
    # §5.2: the majority elects a new leader in a later term.
    new = wait_for(lambda: (s := c.leader(exclude={lid})) and s["term"] > term and s, "a new leader", timeout=20)
    # Check quorum: the old leader, cut off, steps down on its own (asked from inside its namespace).
    cut = wait_for(lambda: (s := c.status_inside(lid)) and s["role"] != "leader" and s, "the old leader to step down",
                   timeout=10)
    frozen = cut["commit"]
    # §5.3: the majority goes on committing; the minority commits nothing.
    target = new["commit"] + 20
    wait_for(lambda: committed_beyond(c, [new["id"]], target), "the majority to commit", timeout=20)
    assert c.status_inside(lid)["commit"] == frozen, "the isolated node committed without a quorum"
    assert frozen < target
    out = cli("heal", "--run-dir", c.path).stdout
    assert "network:" in out, out
    # Catch-up: the old leader follows the new one and reaches its commit index.
    wait_for(lambda: (s := c.status(lid)) and s["role"] == "follower" and s["commit"] >= target and s,
             "the old leader to catch up", timeout=30)


def test_two_three_partition_and_heal(five):
    c = five
    lead = wait_for(c.leader, "a leader", timeout=30)
    minority = sorted({lead["id"], (lead["id"] + 1) % 5})
    majority = sorted(set(range(5)) - set(minority))
    out = cli("partition", ",".join(map(str, minority)), ",".join(map(str, majority)), "--run-dir", c.path).stdout
    assert "network:" in out, out
    new = wait_for(lambda: (s := c.leader(exclude=set(minority))) and s["term"] > lead["term"] and s,
                   "a leader in the majority", timeout=20)
    assert new["id"] in majority
    target = new["commit"] + 20
    wait_for(lambda: committed_beyond(c, majority, target), "the majority to commit", timeout=20)
    stuck = [c.status_inside(n)["commit"] for n in minority]
    assert all(s < target for s in stuck), f"the minority committed: {stuck} vs {target}"
    cli("heal", "--run-dir", c.path)
    wait_for(lambda: committed_beyond(c, range(5), target), "every node to catch up", timeout=30)
    leaders = [s for s in c.statuses().values() if s.get("role") == "leader"]
    assert len(leaders) == 1


def test_a_node_joins_from_a_new_host_and_is_reached_at_the_address_its_config_entry_carries(five):
    c = five
    nodes = AddressBook.of(c.run.settings()).address  # the founders' cluster file knows nodes 0..4 only
    assert "[nodes]" in c.run.config_file.read_text() and '5 = ' not in c.run.config_file.read_text()
    out = cli("join", "--run-dir", c.path).stdout
    assert "node 5 joined the cluster as" in out, out
    host, port = c.address(5)
    assert host.startswith("198.1") and (host, port) != nodes(5)
    # With five voters already it stays a learner (the voting set is full): still a member the leader feeds.
    wait_for(lambda: 5 in (c.leader() or {}).get("learners", []) + (c.leader() or {}).get("voters", []),
             "node 5 to become a member", timeout=40)
    lead = c.leader()
    wait_for(lambda: c.status(5)["applied"] >= lead["commit"], "node 5 to catch up", timeout=20)
    assert c.status(5)["address"] == f"{host}:{port}"
    # It is a member the leader replicates to: only its configuration entry told the others where it is.
    target = c.leader()["commit"] + 10
    wait_for(lambda: committed_beyond(c, [5], target), "node 5 to keep up", timeout=20)
    # Restarted from its data directory, it comes back at its own address (given again: it is in no file).
    cli("kill", 5, "--run-dir", c.path)
    wait_for(lambda: not c.run.pid(5) or c.statuses().get(5) is None, "node 5 to die", timeout=10)
    cli("restart", 5, "--run-dir", c.path)
    target = c.leader()["commit"] + 10
    wait_for(lambda: committed_beyond(c, [5], target), "the restarted node 5 to keep up", timeout=30)
