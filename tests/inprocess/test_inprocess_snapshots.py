"""§7 over real sockets and disks (in-process nodes, cluster/testbed/inprocess.py):
a node that was down (crashed) while the leader compacted its log comes back
through InstallSnapshot, and then agrees with everyone."""

from __future__ import annotations

from tests.node_files import FAST, frame_of


def test_a_node_behind_a_compacted_log_catches_up_from_a_snapshot(cluster):
    c = cluster(3, formation=FAST, raft={"snapshot_entries": 15})
    c.start()
    leader = c.wait_leader()
    follower = min(i for i in c.ids if i != leader)
    c.wait_until(lambda: frame_of(c, leader) >= 5, "frame 5", timeout=20)
    c.crash(follower)
    # The leader's last index bounds what the dead follower can hold (its
    # applied index does not: under load entries wait between append and apply).
    down_at = c.status(leader)["last_index"]
    c.wait_until(lambda: c.status(leader)["snapshot_index"] > down_at + 5, "the leader to compact past it", 20)

    c.start_node(follower)
    target = c.status(leader)["applied"]
    c.wait_until(lambda: c.status(follower)["applied"] >= target, f"the follower to reach {target}", 20)
    # Its row may be written after its status shows the install applied (seen under load).
    c.wait_until(lambda: any(e["type"] == "snapshot" and "installed from the leader" in e["detail"]
                             for e in c.rows(follower, "events.csv")), "the follower's row of the install", 10)
    assert c.status(follower)["frame"] > 0
    c.stop()
    # The entries inside the snapshot it never applied one by one; every one it did apply is everyone's.
    applied = {n: {r["index"]: (r["term"], r["kind"], r["digest"]) for r in c.rows(n, "applied.csv")
                   if r["kind"] != "restart"} for n in c.ids}
    skipped = set(applied[leader]) - set(applied[follower])
    assert skipped, "the follower should have skipped the compacted entries"
    for n in c.ids:
        for index, row in applied[n].items():
            assert applied[leader].get(index, row) == row, (n, index)
    rows = {n: {(r["frame"], r["agent"]): (r["x"], r["y"]) for r in c.rows(n, "positions.csv")} for n in c.ids}
    shared = rows[follower].keys() & rows[leader].keys()
    assert len(shared) > 10 and all(rows[follower][k] == rows[leader][k] for k in shared)
