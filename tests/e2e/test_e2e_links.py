"""Links like a swarm's radio over real processes (issue 21): the link model
at each sender is really applied -- every commit waits out a round trip of
the configured delay -- a run over delayed links still passes `check`, and
agents beyond radio range of each other elect nobody, which `status` says;
and `rafting-cluster links` changes every node's links while it runs."""

from __future__ import annotations

import json
import time

import pytest

from cluster.ports import free_base_port
from cluster.rundir import alive
from cluster.testbed.processes import cli, wait_for
from rafting.net import admin_request_sync
from rafting.records import read_rows

DELAY_MS = 20
HOST = "127.0.0.1"


@pytest.mark.timeout(120)
def test_a_20_ms_link_delays_every_commit_by_a_round_trip_and_the_run_checks(cluster):
    c = cluster(5, links={"delay_ms": DELAY_MS})
    c.start()

    def led_twenty_frames():  # by whoever leads now (a loaded machine may have moved the leadership)
        leader = c.leader()
        st = c.status(leader) if leader is not None else {}
        return (leader, st) if (st.get("latency_ms") or {}).get("count", 0) >= 20 else None
    leader, st = c.wait_until(led_twenty_frames, "a leader that committed 20 frames", timeout=90)
    latency = st["latency_ms"]
    # A frame commits once two followers acknowledged it: out and back over
    # links that each hold a message DELAY_MS -- at least two delays, never less.
    assert latency["p50"] >= 2 * DELAY_MS, latency
    links = st["links"]
    assert links["settings"]["delay_ms"] == DELAY_MS
    assert all(peer["delayed"] > 0 for peer in links["peers"].values()), links
    c.stop()
    done = cli("check", c.run.path, check=False)
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.timeout(120)
def test_agents_beyond_radio_range_elect_no_leader_and_status_says_why(cluster):
    c = cluster(3, links={"range": 0.01})
    c.start()

    def all_out_of_range():
        st = c.statuses()
        return len(st) == 3 and all(len((s.get("links") or {}).get("out_of_range", {})) == 2 for s in st.values())
    c.wait_until(all_out_of_range, "every node to find both peers out of range", timeout=30)
    # Long enough for several elections to have been won over a clean link (150-300 ms each).
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        assert c.leader() is None
        time.sleep(0.1)
    peers = ",".join(f"{i}={c.address(i)[0]}:{c.address(i)[1]}" for i in c.ids)  # no supervisor: name the nodes
    rows = json.loads(cli("status", "--json", "--run-dir", c.run.path, "--peers", peers).stdout)
    assert len(rows) == 3 and all(r["leader"] is None for r in rows), rows
    assert all(r["why"].startswith("out of range of ") and r["why"].endswith("; range 0.01 m") for r in rows), rows
    table = cli("status", "--run-dir", c.run.path, "--peers", peers).stdout
    assert "out of range of" in table
    events = [r for i in c.ids for r in c.rows(i, "events.csv") if r["type"] == "out of range"]
    assert len(events) == 6, events  # each node, once for each of its two peers


@pytest.mark.timeout(120)
def test_the_links_verb_reaches_every_node_is_recorded_and_drawn(tmp_path):
    run, base = tmp_path / "run", free_base_port(HOST, 6)
    cli("up", "--agents", 3, "--base-port", base, "--run-dir", run, "--detach")
    try:
        said = cli("links", "--delay-ms", 30, "--run-dir", run).stdout
        assert "delay_ms 30 for every link" in said and "held by every node that runs" in said, said
        cli("links", "--loss", 1, "--pair", "0,1", "--run-dir", run)
        refused = cli("links", "--loss", 2, "--run-dir", run, check=False)
        assert refused.returncode != 0 and "loss must be a probability" in refused.stdout + refused.stderr
        nothing = cli("links", "--run-dir", run, check=False)
        assert nothing.returncode != 0 and "say what to change" in nothing.stdout + nothing.stderr
        token = (run / "token").read_text().strip()

        def links_of(i: int) -> dict:
            return admin_request_sync((HOST, base + i), "rafting", token, {"op": "status"}, 1.0)["links"]["settings"]

        def everyone_holds_both() -> bool:
            return all(s["delay_ms"] == 30 and s["pair"] == [{"a": 0, "b": 1, "loss": 1.0}]
                       for s in map(links_of, range(3)))
        wait_for(everyone_holds_both, "every node to hold both changes", timeout=20)
        pids = [int((run / "nodes" / str(i) / "pid").read_text()) for i in range(3)]
    finally:
        cli("down", "--run-dir", run, check=False)
    assert not [p for p in pids if alive(p)], "a node outlived `down`"
    rows = [r for r in read_rows(run / "events.csv") if r["type"] == "links" and r["node"] == ""]
    assert [r["detail"].split(";")[0] for r in rows] == ["delay_ms 30 for every link", "loss 1 for pair 0,1"], rows
    cli("plot", run)
    assert (run / "figures" / "positions.png").stat().st_size > 0
