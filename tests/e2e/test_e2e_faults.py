"""Fault verbs that tell the truth (issue 17 items 1, 2, 5 and 6), in both modes:
loopback always, `--netns` as root.

- A partition replaces the whole fault state: what `partition`, `isolate`
  and `heal` print is who hears whom, shown by who elects and who commits
  (tests/e2e/hearing.py).
- They wait for every node's answer and fail naming a node that did not
  apply them; the supervisor keeps the state and gives it to a node that
  restarts or resumes.
- A paused node dies with a SIGKILLed supervisor (the kernel's parent-death
  signal), and the netns reaper stops a paused node too.
- `down` succeeds only once the supervisor is gone, and never removes a live
  supervisor's files.
- Done when: isolate, partition, partition, heal, with a pause and a restart
  between, each cuts exactly what it prints, and after heal every node
  commits within 2 s.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from cluster.cli import live as cli_live

from cluster.supervisor import netns
from cluster.cli import main
from cluster.rundir import RunDir, alive
from cluster.testbed.namespaces import UNAVAILABLE
from cluster.testbed.processes import wait_for
from rafting.settings import ClusterSettings, Settings
from tests.e2e.hearing import Running, heal_and_time_it, hears_exactly, kill_supervisor_and_wait, printed_groups

needs_netns = pytest.mark.skipif(UNAVAILABLE is not None, reason=f"network namespaces: {UNAVAILABLE}")
MODES = ["loopback", pytest.param("netns", marks=needs_netns)]

HEAL_S = 2.0
"""After heal every node commits within this (issue 17's bound), counted from
heal's answer: the network (or every node) is healed when it answers; the
time the CLI took to start is printed beside."""


def csv(nodes) -> str:
    return ",".join(map(str, sorted(nodes)))


# --- item 1: a partition replaces, in both modes -------------------------------------------------


@pytest.mark.timeout(240)
@pytest.mark.parametrize("mode", MODES)
def test_a_partition_replaces_the_fault_state_instead_of_adding_to_it(tmp_path, mode):
    with Running(mode, tmp_path, 3) as c:
        wait_for(c.leader, "a leader", timeout=30)
        isolated = c.cli("isolate", 2).stdout
        hears_exactly(c, [[2], [0, 1]])
        cut = c.cli("partition", 0).stdout
        # {1, 2} is the majority now: node 2's isolation ended with the new partition.
        hears_exactly(c, [[0], [1, 2]])
        assert printed_groups(isolated) == [[2], [0, 1]], isolated
        assert printed_groups(cut) == [[0], [1, 2]], cut


# --- item 2: every node's answer; the state kept and given again ---------------------------------


@pytest.mark.timeout(240)
def test_heal_while_a_node_is_paused_fails_naming_it_and_its_resume_heals_it(tmp_path):
    with Running("loopback", tmp_path, 3) as c:
        wait_for(c.leader, "a leader", timeout=30)
        c.cli("isolate", 0)
        c.cli("kill", 0)
        c.cli("restart", 0)  # restarted inside the cut, it is cut off from its first moment
        hears_exactly(c, [[0], [1, 2]])
        c.cli("pause", 0)
        healed = c.cli("heal", check=False)
        assert healed.returncode == 1, healed
        assert "node 0" in healed.stderr and "paused" in healed.stderr, healed.stderr
        resumed = c.cli("resume", 0).stdout
        assert "healed" in resumed, resumed
        hears_exactly(c, [[0, 1, 2]])


# --- item 5: a paused node outlives no supervisor ---------------------------------------------------


@pytest.mark.timeout(180)
@pytest.mark.parametrize("mode", MODES)
def test_a_paused_node_dies_with_its_sigkilled_supervisor(tmp_path, mode):
    with Running(mode, tmp_path, 3) as c:
        wait_for(c.leader, "a leader", timeout=30)
        c.cli("pause", 1)
        left = kill_supervisor_and_wait(c, timeout=5.0)
        assert not left, f"nodes outlived their SIGKILLed supervisor: pids {left}"
        if mode == "netns":
            prefix = netns.Network.load(c.path).prefix if (c.path / netns.STATE_FILE).exists() else None
            wait_for(lambda: prefix is None or not netns.leftovers(prefix), "the reaper to remove the network",
                     timeout=20)


@pytest.mark.timeout(120)
def test_the_netns_reaper_resumes_and_stops_a_paused_node_of_its_run(cluster):
    c = cluster(1)
    c.start()
    c.wait_leader(timeout=30)
    c.kill(0, signal.SIGSTOP)
    gone = subprocess.Popen(["true"])
    gone.wait()  # a supervisor pid that is no longer there
    reaper = subprocess.run([sys.executable, "-m", "cluster.supervisor.netns_reaper", "reap", str(c.run.path), str(gone.pid)],
                            capture_output=True, text=True, timeout=60)
    assert reaper.returncode == 0, reaper.stderr
    code = c.wait_exit(0, timeout=5)
    assert code is not None


# --- item 6: down tells the truth, and spares a live supervisor's files -------------------------------


@pytest.mark.timeout(240)
@pytest.mark.parametrize("mode", MODES)
def test_down_of_a_sigstopped_supervisor_stops_it_and_exits_0_only_once_it_is_gone(tmp_path, mode):
    with Running(mode, tmp_path, 3) as c:
        wait_for(c.leader, "a leader", timeout=30)
        sup, pids = c.supervisor_pid(), c.pids()
        os.kill(sup, signal.SIGSTOP)
        try:
            done = c.cli("down", check=False)
            assert done.returncode == 0 and not alive(sup), (done, alive(sup))
            assert not [p for p in pids if alive(p)]
            assert not c.run.control_socket.exists() and not c.run.supervisor_pid_file.exists()
        finally:
            if alive(sup):
                os.kill(sup, signal.SIGKILL)


@pytest.mark.parametrize("netns_run", [False, True], ids=["loopback", "netns"])
def test_down_never_removes_a_live_supervisors_files(tmp_path, monkeypatch, capsys, netns_run):
    run = RunDir(tmp_path / "run")
    run.path.mkdir()
    run.config_file.write_text(Settings(cluster=ClusterSettings(agents=2, netns=netns_run)).to_toml())
    run.write_token()
    # A supervisor that will not stop (SIGTERM ignored), as cluster/pids.py knows one: it runs
    # cluster.cli and names the run.
    script = tmp_path / "cluster.cli.py"
    script.write_text("import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                      "print('ready', flush=True)\nwhile True:\n    time.sleep(1)\n")
    sup = subprocess.Popen([sys.executable, str(script), str(run.path)], stdout=subprocess.PIPE, text=True)
    try:
        assert sup.stdout.readline() == "ready\n"
        run.supervisor_pid_file.write_text(f"{sup.pid}\n")
        run.control_socket.write_text("")  # it does not answer on it
        assert run.supervisor_pid() == sup.pid
        monkeypatch.setattr(cli_live, "SUPERVISOR_STOP_S", 1.0)
        code = main(["down", "--run-dir", str(run.path)])
        out = capsys.readouterr()
        assert code == 1, out
        assert f"pid {sup.pid}" in out.out + out.err and "still running" in out.out + out.err, out
        assert run.control_socket.exists() and run.supervisor_pid_file.exists()
        assert sup.poll() is None
    finally:
        sup.kill()
        sup.wait(5)


# --- done when: isolate, partition, partition, heal, with a pause and a restart between -------------


@pytest.mark.timeout(420)
@pytest.mark.parametrize("mode", MODES)
def test_isolate_partition_partition_heal_with_a_pause_and_a_restart_cut_exactly_what_they_print(tmp_path, mode):
    with Running(mode, tmp_path, 5) as c:
        everyone = set(c.ids)
        l0 = wait_for(c.leader, "a leader", timeout=30)["id"]

        out = c.cli("isolate", l0).stdout
        assert printed_groups(out) == [[l0], sorted(everyone - {l0})], out
        l1 = hears_exactly(c, printed_groups(out))["id"]
        assert l1 != l0

        paused = min(everyone - {l0, l1})
        c.cli("pause", paused)
        cut = {l1, paused}  # the old leader's side is the majority now
        done = c.cli("partition", csv(cut), check=False)
        groups = printed_groups(done.stdout + done.stderr)
        assert groups == [sorted(cut), sorted(everyone - cut)], done
        if mode == "loopback":  # the paused node holds the old block set until it resumes
            assert done.returncode == 1 and f"node {paused}" in done.stderr and "paused" in done.stderr, done
        else:  # the network does not need the node
            assert done.returncode == 0, done
        hears_exactly(c, groups, away={paused})

        c.cli("resume", paused)
        restarted = max(everyone - cut - {l0})
        c.cli("kill", restarted)
        c.cli("restart", restarted)
        hears_exactly(c, groups)

        cut = {l0, min(everyone - {l0, l1, paused, restarted})}
        out = c.cli("partition", csv(cut)).stdout
        assert printed_groups(out) == [sorted(cut), sorted(everyone - cut)], out
        hears_exactly(c, printed_groups(out))

        out, with_cli, after = heal_and_time_it(c)
        print(f"\n{mode}: every node committed {after:.3f} s after heal answered ({with_cli:.3f} s after "
              f"`rafting-cluster heal` was started)")
        assert printed_groups(out) == [sorted(everyone)], out
        assert after <= HEAL_S, f"{mode}: every node committed only {after:.2f} s after heal answered"
        hears_exactly(c, [sorted(everyone)])
