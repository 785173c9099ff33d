"""The rows of what the nodes' cores observed (rafting/agent/raft_rows.py,
issue 20 item 5) in a finished run: the `events` table shows them with
`--raft` (and `--all`), with their detail, and leaves them out by default so
that it still reads like the paper's Table III; they are no `failure` rows,
and the summary and the check judge a run with them as without them."""

from __future__ import annotations

import csv
import json

import pytest

from cluster.cli import main
from cluster.record import report
from cluster.record.check import check
from rafting.records import EVENT_FIELDS
from tests.cluster.synthetic import build_run, event, failover_events, write_csv

RAFT_ROWS = {  # node -> rows its core observed during scenario D's failover (tests/cluster/synthetic.py)
    1: [(4.6, 35, "pre-vote", 1, 2, "asking 0, 2 for term 2"),
        (4.65, 35, "pre-vote", 1, 2, "won for term 2: granted by 1, 2")],
    2: [(4.62, 35, "vote", 2, 2, "pre-vote granted to 1 for term 2"),
        (4.72, 35, "vote", 2, 2, "granted to 1 for term 2"),
        (5.225, 39, "vote-refused", 2, 3, "ignored 0's vote request for term 4: leader lease (heard from leader 2)"),
        (5.3, 39, "append-rejected", 2, 3, "from leader 2 at index 40 (term 3): our log ends at 38")],
    0: [(6.1, 50, "truncate", 0, 3, "discarding log entries 36..37: entry 36 is of term 1 here, of term 2 at leader 1")],
}


def _insert(run, node, rows) -> None:
    """`rows` into the node's events.csv at their times (before its `stop`, as a node writes them)."""
    path = run.node_dir(node) / "events.csv"
    with open(path, newline="") as f:
        old = [tuple(r) for r in list(csv.reader(f))[1:]]
    write_csv(path, EVENT_FIELDS, sorted(old + [event(*r) for r in rows], key=lambda r: float(r[1])))


@pytest.fixture
def runs(tmp_path):
    """The same failover run twice: as it was, and with the Raft rows."""
    out = []
    for name, extra in (("plain", False), ("raft", True)):
        run, _, _ = build_run(tmp_path / name, agents=3, frames=80)
        failover_events(run)
        if extra:
            for node, rows in RAFT_ROWS.items():
                _insert(run, node, rows)
        report.finish(run)
        out.append(run)
    return out


def test_the_table_leaves_them_out_unless_asked_and_then_shows_their_detail(runs):
    plain, raft = runs
    assert report.events_table(raft) == report.events_table(plain)
    table = report.events_table(raft, raft=True)
    lines = table.splitlines()
    at = lines[1].index("detail")
    assert [line[at:] for line in lines if line.startswith("truncate")] == [RAFT_ROWS[0][0][5]]
    assert sum(line.startswith(("vote", "pre-vote", "append-rejected")) for line in lines) == 6
    assert report.events_table(raft, everything=True).count("\nvote ") == 2


def test_they_are_no_failure_rows_and_change_no_verdict(runs):
    plain, raft = runs
    a, b = (report.summary(r, write=False) for r in runs)
    for key in ("elections", "leaders", "failovers", "failover_median_s", "terms_with_two_leaders", "converged"):
        assert a[key] == b[key], key
    assert b["event_counts"]["failure"] == a["event_counts"]["failure"] == 1
    assert b["event_counts"]["vote"] == 2 and "vote" not in a["event_counts"]
    verdict = lambda run: [(v.name, v.result) for v in check(run)]  # noqa: E731
    assert verdict(raft) == verdict(plain)


def test_events_raft_and_json_from_the_command_line(runs, capsys):
    _, raft = runs
    assert main(["events", str(raft.path), "--raft"]) == 0
    out = capsys.readouterr().out
    assert "ignored 0's vote request for term 4: leader lease" in out
    assert main(["events", str(raft.path), "--json"]) == 0
    assert not [r for r in json.loads(capsys.readouterr().out) if r["type"] == "vote"]
    assert main(["events", str(raft.path), "--json", "--raft"]) == 0
    votes = [r for r in json.loads(capsys.readouterr().out) if r["type"] == "vote"]
    assert [v["detail"] for v in votes] == ["pre-vote granted to 1 for term 2", "granted to 1 for term 2"]
