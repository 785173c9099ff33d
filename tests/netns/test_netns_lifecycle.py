"""What `--netns` leaves behind: nothing.  A SIGKILLed supervisor's nodes
follow it, its reaper deletes the run's namespaces and links, and `down`
after that finds nothing left.  Without the privilege, `--netns` refuses at
once with the reason; a block already in use on the host is refused too; in
a loopback run the same fault verbs say that they acted in-process."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import pytest

from cluster.supervisor import netns
from cluster.rundir import RunDir, alive
from cluster.testbed.processes import wait_for
from tests.e2e.test_e2e_cluster import Up
from cluster.testbed.namespaces import UNAVAILABLE, NetnsCluster
from cluster.testbed.processes import CLI, REPO, cli

needs_netns = pytest.mark.skipif(UNAVAILABLE is not None, reason=f"network namespaces: {UNAVAILABLE}")


@needs_netns
def test_a_sigkilled_supervisors_namespaces_and_links_are_removed_and_down_finds_nothing_left(tmp_path):
    with NetnsCluster(tmp_path, 3) as c:
        run = RunDir(c.path)
        nodes = [run.pid(n) for n in run.node_ids()]
        assert len(netns.leftovers(c.prefix)) >= 4  # 3 node namespaces, the hub, the supervisor's link
        os.kill(run.supervisor_pid(), signal.SIGKILL)
        wait_for(lambda: not any(alive(p) for p in nodes), "the nodes to follow their supervisor", timeout=15)
        wait_for(lambda: not netns.leftovers(c.prefix), "the reaper to remove the network", timeout=20)
        done = cli("down", "--run-dir", c.path)
        assert "no namespace or link left" in done.stdout, done.stdout


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root and setpriv to drop "
                    "capabilities")
def test_netns_without_the_privilege_fails_at_once_with_the_reason(tmp_path):
    # Root still, but with every capability dropped: what a container without CAP_NET_ADMIN sees.
    done = subprocess.run(["setpriv", "--inh-caps=-all", "--bounding-set=-all",
                           sys.executable, *CLI[1:], "up", "--agents", "3", "--netns", "--run-dir", tmp_path / "run"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 2, done
    assert "--netns: cannot create a network namespace" in done.stderr and "CAP_NET_ADMIN" in done.stderr, done.stderr
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_a_block_in_use_on_the_host_is_refused_naming_what_holds_it(monkeypatch):
    monkeypatch.setattr(netns, "_root_networks", lambda: [(netns.ipaddress.ip_network("198.18.4.0/22"), "eth7")])
    with pytest.raises(netns.NetnsError, match=r"198\.18\.0\.0/15.*in use on this host: 198\.18\.4\.0/22 on eth7"):
        netns.pick_subnet()


def test_another_runs_subnet_is_skipped_not_refused(monkeypatch):
    taken = netns.ipaddress.ip_network("198.18.7.0/24")
    monkeypatch.setattr(netns, "_root_networks", lambda: [(taken, "rftab12c-s"),
                                                          (netns.ipaddress.ip_network("0.0.0.0/0"), "eth0")])
    picks = {netns.pick_subnet() for _ in range(200)}
    assert taken not in picks and all(p.subnet_of(netns.BLOCK) and p.prefixlen == 24 for p in picks)


@pytest.mark.timeout(120)
def test_loopback_partition_isolate_and_heal_say_they_act_in_process(tmp_path):
    with Up(tmp_path, 3) as up:
        assert "in-process" in cli("isolate", "0", "--run-dir", up.run).stdout
        assert "in-process" in cli("heal", "--run-dir", up.run).stdout
        assert "in-process" in cli("partition", "0", "1,2", "--run-dir", up.run).stdout
        bad = cli("partition", "0", "1", "--run-dir", up.run, check=False)
        assert bad.returncode == 2 and "must hold every node" in bad.stderr
        assert "in-process" in cli("heal", "--run-dir", up.run).stdout
