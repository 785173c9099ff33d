"""Issue 16 item 2 over real processes: when a majority of the voters truly
lost synced records, `status` names each abstaining node, the term it lost
them in and what it waits for, and warns that no election can succeed; the
operator's way out -- `rafting-cluster forget-lost-tail` for a running node,
`rafting-node --forget-lost-tail` for one being started -- ends the
abstention (refused without the flag that accepts the risk), and the
cluster elects a leader again.

The loss is made as tests/inprocess/test_inprocess_lost_tail.py makes it:
every node SIGKILLed, then one bit of the last synced record of nodes 0 and
1 flipped."""

from __future__ import annotations

import signal

from cluster.testbed.processes import cli
from rafting.abstention import FORGET_FLAG, RISK

FAST = {"dt": 0.05}


def _flip_last_record(c, node: int) -> None:
    segment = sorted((c.node_dir(node) / "raft" / "log").glob("*.seg"))[-1]
    data = bytearray(segment.read_bytes())
    data[-3] ^= 0x20  # a bit of the last record's payload
    segment.write_bytes(bytes(data))


def test_a_majority_that_lost_synced_records_is_named_by_status_and_forgetting_it_lets_a_leader_be_elected(cluster):
    c = cluster(3, formation=FAST)
    c.start()
    leader = c.wait_leader()
    c.wait_until(lambda: c.status(leader)["commit"] >= 10, "ten commits", timeout=20)
    target = c.status(leader)["commit"]
    c.wait_until(lambda: all(s["applied"] >= target for s in c.statuses().values()), "all in step", timeout=20)
    for node in c.ids:
        c.kill(node, signal.SIGKILL)
        c.wait_exit(node)
    for node in (0, 1):
        _flip_last_record(c, node)
    c.start([0, 1])

    def abstaining() -> int:
        terms = {c.status(n)["lost_tail_term"] for n in (0, 1)}
        return terms.pop() if len(terms) == 1 else 0  # the term both lost records in

    lost = c.wait_until(abstaining, "nodes 0 and 1 to abstain", timeout=20)

    peers = ",".join(f"{n}=127.0.0.1:{c.address(n)[1]}" for n in c.ids)
    shown = cli("status", "--peers", peers, "--token-file", c.run.token_file).stdout
    assert shown.count(f"abstains: lost synced entries in term {lost}; waits for") == 2, shown
    assert "WARNING: no leader, and a majority of the voters abstain (nodes 0, 1)" in shown, shown

    # Node 0 alone from here, so that nothing but the operator ends an abstention.
    c.kill(1, signal.SIGTERM)
    assert c.wait_exit(1) == 0
    refused = cli("forget-lost-tail", 0, "--run-dir", c.run.path, check=False)
    assert refused.returncode == 1 and RISK in refused.stderr
    assert c.status(0)["lost_tail_term"] == lost

    done = cli("forget-lost-tail", 0, FORGET_FLAG, "--run-dir", c.run.path, check=False)
    assert done.returncode == 0, done.stderr
    assert "node 0 no longer abstains" in done.stdout
    assert c.status(0)["lost_tail_term"] == 0
    again = cli("forget-lost-tail", 0, FORGET_FLAG, "--run-dir", c.run.path, check=False)
    assert again.returncode == 1 and "not abstaining" in again.stderr
    down = cli("forget-lost-tail", 1, FORGET_FLAG, "--run-dir", c.run.path, check=False)
    assert down.returncode == 1 and "cannot be reached" in down.stderr

    # Node 1 is given the node option as it starts again; then the two elect a leader.
    c.start_node(1, extra=["--forget-lost-tail"])
    c.wait_until(lambda: c.status(1)["lost_tail_term"] == 0, "node 1 to stop abstaining", timeout=20)
    leader = c.wait_leader(timeout=10)
    assert leader in (0, 1)

    for node in (0, 1):
        rows = [e["detail"] for e in c.rows(node, "events.csv") if e["type"] == "abstain"]
        assert rows[0].startswith(f"lost synced entries in term {lost}"), rows
        assert any(r.startswith("forgotten by the operator") and RISK in r for r in rows), rows
    assert "--forget-lost-tail" in [r for r in (e["detail"] for e in c.rows(1, "events.csv"))
                                    if r.startswith("forgotten")][0]
    assert RISK in c.log_text(0) and RISK in c.log_text(1)  # the warnings in the nodes' logs
