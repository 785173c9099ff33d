"""`propose` with `wait` over real sockets (in-process nodes,
cluster/testbed/inprocess.py): the answer is a success only
if the entry applied at the proposal's index is the proposal (same term,
§5.3 Log Matching); proposals past `max_entry_bytes` are refused."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from rafting.settings import RaftTable

SLOW_ELECTIONS = {"election_min_ms": 600.0, "election_max_ms": 1200.0}


def test_a_proposal_overwritten_by_another_leaders_entry_is_answered_superseded(cluster):
    c = cluster(3, raft=SLOW_ELECTIONS)
    c.start()
    old = c.wait_leader()
    others = [i for i in c.ids if i != old]
    # Cut the leader off: it still takes the proposal, but cannot commit it.
    c.request(old, {"op": "partition", "peers": others})
    for i in others:
        c.request(i, {"op": "partition", "peers": [old]})
    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(c.request, old, {"op": "propose", "data": b"lost", "wait": True, "timeout": 30.0}, 35.0)
        new = c.wait_leader(others, timeout=15)
        c.wait_until(lambda: c.status(new)["commit"] > c.status(old)["last_index"] + 2, "the new leader commits past it")
        for i in c.ids:
            c.request(i, {"op": "heal"})
        answer = pending.result(40)
    assert "index" in answer and "term" in answer, answer
    assert answer.get("outcome") == "superseded" and "superseded, retry" in answer.get("error", ""), answer
    applied = {int(r["index"]): int(r["term"]) for r in c.rows(old, "applied.csv")}
    assert applied[answer["index"]] != answer["term"]  # what the old leader applied there is not the proposal


def test_a_proposal_past_the_entry_size_limit_gets_a_clear_error(cluster):
    c = cluster(1)
    c.start()
    c.wait_leader()
    last = c.status(0)["last_index"]
    too_big = b"x" * (RaftTable().max_entry_bytes + 1)
    answer = c.request(0, {"op": "propose", "data": too_big, "wait": True}, timeout=10)
    assert "EntryTooLarge" in answer.get("error", "") and "max_entry_bytes" in answer["error"], answer
    fits = c.request(0, {"op": "propose", "data": b"y" * RaftTable().max_entry_bytes, "wait": True}, timeout=10)
    assert "error" not in fits and fits["index"] > last, fits
