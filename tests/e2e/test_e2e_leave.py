"""`rafting-cluster leave` for real: a node is stopped only once a
configuration without it is committed.  A leader whose two followers are
paused appends the removal and cannot commit it -- the verb exits 1, says
why, and the node keeps running; the supervisor once stopped it and said it
had left while the survivors still listed it as a voter."""

from __future__ import annotations

import pytest

from cluster.rundir import alive
from cluster.testbed.processes import wait_for
from tests.e2e.test_e2e_cluster import Up, cli, leader_of, statuses


@pytest.mark.timeout(180)
def test_leave_of_a_leader_cut_off_from_its_majority_fails_and_leaves_it_running(tmp_path):
    # Without Check-Quorum the cut-off leader stays leader, so the removal is surely appended.
    with Up(tmp_path, 3, "--no-check-quorum") as up:
        first = wait_for(lambda: (l := leader_of(up.run)) and l["frame"] >= 5 and l, "frame 5", timeout=30)
        leader, followers = first["id"], sorted({0, 1, 2} - {first["id"]})
        for f in followers:
            cli("pause", f, "--run-dir", up.run)
        done = cli("leave", leader, "--run-dir", up.run, check=False, timeout=60)
        assert done.returncode == 1, done.stdout + done.stderr
        assert "was not committed" in done.stderr and "keeps running" in done.stderr, done.stderr
        assert alive(first["pid"])
        assert not (up.run / "nodes" / str(leader) / "left").exists()

        # Once the followers are back, the removal it appended is committed after all.
        for f in followers:
            cli("resume", f, "--run-dir", up.run)
        # (a new leader proposes frames only once its term's first entry, and all before it, is committed)
        wait_for(lambda: (l := leader_of(up.run)) and l["id"] in followers and leader not in l["voters"]
                 and l["frame"] > first["frame"] + 5, "the survivors to commit the removal", timeout=30)
        # Asked again, the leave sees its configuration committed and stops the node.
        done = cli("leave", leader, "--run-dir", up.run, timeout=60)
        assert "a configuration without it is committed" in done.stdout
        wait_for(lambda: not alive(first["pid"]), "the node to stop")
        rows = {s["id"]: s for s in statuses(up.run)}
        assert rows[leader]["state"] == "left" and all(leader not in rows[f]["voters"] for f in followers)
