"""Links like a swarm's radio over real processes (issue 21): the link model
at each sender is really applied -- every commit waits out a round trip of
the configured delay -- a run over delayed links still passes `check`, and
agents beyond radio range of each other elect nobody, which `status` says."""

from __future__ import annotations

import json
import time

import pytest

from cluster.testbed.processes import cli

DELAY_MS = 20


@pytest.mark.timeout(120)
def test_a_20_ms_link_delays_every_commit_by_a_round_trip_and_the_run_checks(cluster):
    c = cluster(5, links={"delay_ms": DELAY_MS})
    c.start()
    leader = c.wait_leader(timeout=30)
    c.wait_until(lambda: c.status(leader)["frame"] >= 30, "frame 30", timeout=60)
    latency = c.status(leader)["latency_ms"]
    # A frame commits once two followers acknowledged it: out and back over
    # links that each hold a message DELAY_MS -- at least two delays, never less.
    assert latency["count"] >= 20 and latency["p50"] >= 2 * DELAY_MS, latency
    links = c.status(leader)["links"]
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
