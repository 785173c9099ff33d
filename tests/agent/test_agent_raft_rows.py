"""The core's observations become events.csv rows (rafting/agent/raft_rows.py,
issue 20 item 5): what each row says, that a node's Telemetry writes them
from the Readys its driver carries out, and that a storm of them is held to
a burst a window with nothing lost from the count."""

from __future__ import annotations

from types import SimpleNamespace

from rafting.agent.raft_rows import RaftRows, describe
from rafting.agent.telemetry import Telemetry
from rafting.raft import RequestVote, RequestVoteResponse
from rafting.raft.observations import AppendRejected, LogTruncated, Refusal, RoundEnded, RoundStarted, VoteCast
from rafting.records import read_events
from rafting.settings import Settings
from tests.raft.harness import Network


def test_each_observation_reads_as_a_row():
    assert describe(VoteCast(2, 5, False, True)) == ("vote", "granted to 2 for term 5", 5)
    assert describe(VoteCast(2, 5, True, True)) == ("vote", "pre-vote granted to 2 for term 5", 5)
    assert describe(VoteCast(2, 5, False, False, Refusal.STALE_LOG, "its last entry 3 of term 2, ours 4 of term 2")) \
        == ("vote-refused", "refused to 2 for term 5: stale log (its last entry 3 of term 2, ours 4 of term 2)", 5)
    assert describe(VoteCast(3, 5, False, False, Refusal.LEASE, "heard from leader 1", answered=False)) \
        == ("vote-refused", "ignored 3's vote request for term 5: leader lease (heard from leader 1)", 5)
    assert describe(RoundStarted(6, True, False, (2, 3, 4))) == ("pre-vote", "asking 2, 3, 4 for term 6", 6)
    assert describe(RoundEnded(6, True, False, (1,), (2, 3))) \
        == ("pre-vote", "lost for term 6: refused by 2, 3; granted by 1", 6)
    assert describe(RoundEnded(6, False, False, (1,), (2, 3))) \
        == ("election", "lost term 6: refused by 2, 3; granted by 1", 6)
    assert describe(AppendRejected(2, 4, 12, 4, None, 10)) \
        == ("append-rejected", "from leader 2 at index 12 (term 4): our log ends at 10", None)
    assert describe(AppendRejected(2, 4, 12, 4, 3, 14))[1] == "from leader 2 at index 12 (term 4): we hold term 3 there"
    assert describe(LogTruncated(101, 126, 3, 4, 2)) == (
        "truncate", "discarding log entries 101..126: entry 101 is of term 3 here, of term 4 at leader 2", None)


def test_a_round_begun_for_real_or_won_for_real_is_left_to_the_candidate_and_leader_rows():
    assert describe(RoundStarted(6, False, False, (2, 3))) is None
    assert describe(RoundEnded(6, False, True, (1, 2), ())) is None


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_storm_is_held_to_a_burst_a_window_and_the_rest_is_counted_in_one_row():
    rows, clock = [], _Clock()
    limiter = RaftRows(lambda kind, detail, term: rows.append((kind, detail)), clock, burst=3, window_s=1.0)
    for n in range(10):
        limiter.observed([AppendRejected(2, 4, 12 + n, 4, None, 10)])
        limiter.observed([VoteCast(3 + n, 5, False, True)])  # another type: a budget of its own
    assert [k for k, _ in rows] == ["append-rejected", "vote"] * 3
    limiter.flush()  # the window has not ended: nothing yet
    assert len(rows) == 6
    clock.now += 1.0
    limiter.flush()
    told = rows[6:]
    assert sorted(k for k, _ in told) == ["append-rejected", "vote"]
    detail = dict(told)["append-rejected"]
    assert detail.startswith("7 more append-rejected rows within 1.0 s held back (repeats, or past 3 a 1 s)")
    assert detail.endswith("the last: from leader 2 at index 21 (term 4): our log ends at 10")
    limiter.flush()
    assert len(rows) == 8  # told once
    limiter.observed([VoteCast(3, 6, False, True)])  # a new window: written again
    assert rows[-1] == ("vote", "granted to 3 for term 6")


def test_a_row_the_same_as_the_last_of_its_type_is_counted_as_a_repeat():
    """A starved learner answers queued probes at once, each rejected alike:
    one row, and the count of its repeats once the window ends."""
    rows, clock = [], _Clock()
    limiter = RaftRows(lambda kind, detail, term: rows.append(detail), clock, burst=10, window_s=1.0)
    limiter.observed([AppendRejected(3, 1, 2, 1, None, 1)] * 10)
    limiter.observed([AppendRejected(3, 1, 5, 1, None, 1)])  # another row: written
    assert rows == ["from leader 3 at index 2 (term 1): our log ends at 1",
                    "from leader 3 at index 5 (term 1): our log ends at 1"]
    clock.now += 1.0
    limiter.flush()
    assert rows[2].startswith("9 more append-rejected rows within 1.0 s held back")


def test_what_is_held_back_is_told_when_the_next_row_of_its_type_opens_a_window_or_the_node_stops():
    rows, clock = [], _Clock()
    limiter = RaftRows(lambda kind, detail, term: rows.append(detail), clock, burst=1, window_s=1.0)
    limiter.observed([VoteCast(3 + n, 5, False, True) for n in range(3)])
    clock.now += 2.0
    limiter.observed([VoteCast(3, 6, False, True)])
    assert rows[1].startswith("2 more vote rows") and rows[2] == "granted to 3 for term 6"
    limiter.observed([VoteCast(4, 6, False, True)])
    limiter.flush(everything=True)
    assert rows[3].startswith("1 more vote row within")


def _telemetry(tmp_path, raft) -> Telemetry:
    machine = SimpleNamespace(swarm=SimpleNamespace(frame=7))
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node))
    return Telemetry(raft.id, Settings(), tmp_path / str(raft.id), raft, machine, peers, started=0.0)


def test_the_nodes_write_their_votes_rounds_rejections_and_truncations(tmp_path):
    """An election among three nodes run by the agent's own driver and
    telemetry.  Node 3 holds entries 3..4 of term 3 that nobody else has
    (a deposed leader's): it refuses node 1 for its stale log, node 2
    grants; then the new leader's appends are rejected by node 3 and
    replace its suffix."""
    net = Network(logs={1: [1, 2], 2: [1, 2], 3: [1, 3, 3]}, terms=3)
    tel = {n: _telemetry(tmp_path, net.nodes[n]) for n in net.nodes}
    for n, t in tel.items():
        net.drivers[n].events = t
    net.elect(1)
    assert net.nodes[3].log.term_at(3) == 2  # replaced
    for t in tel.values():
        t.close()
    rows = {n: [(e.type, e.detail, e.term, e.node, e.frame) for e in read_events(tmp_path / str(n) / "events.csv")]
            for n in tel}
    one, two, three = ([r[:3] for r in rows[n]] for n in (1, 2, 3))
    assert ("pre-vote", "asking 2, 3 for term 4", 4) in one
    assert ("pre-vote", "won for term 4: granted by 1, 2", 4) in one
    assert ("vote", "pre-vote granted to 1 for term 4", 4) in two
    assert ("vote", "granted to 1 for term 4", 4) in two
    assert ("vote-refused", "pre-vote refused to 1 for term 4: stale log (its last entry 3 of term 2, "
            "ours 4 of term 3)", 4) in three
    assert ("append-rejected", "from leader 1 at index 3 (term 2): we hold term 3 there", 4) in three
    assert ("truncate", "discarding log entries 3..4: entry 3 is of term 3 here, of term 2 at leader 1", 4) in three
    assert all(r[3] == n and r[4] == 7 for n in rows for r in rows[n])  # the writer's row, at its frame
    assert not any(r[0] == "failure" for n in rows for r in rows[n])


def test_the_votes_a_leader_lease_ignores_are_written_by_the_follower_that_ignored_them(tmp_path):
    net = Network()
    net.elect(1)
    t = _telemetry(tmp_path, net.nodes[2])
    net.drivers[2].events = t
    net.step(2, 3, RequestVote(term=5, candidate_id=3, last_log_index=9, last_log_term=1, pre_vote=True))
    t.close()
    [row] = [e for e in read_events(tmp_path / "2" / "events.csv") if e.type == "vote-refused"]
    assert row.detail == ("ignored 3's pre-vote request for term 5: leader lease "
                          "(heard from leader 1 within the minimum election timeout)")
    assert not net.sent_of(RequestVoteResponse, src=2, dst=3)


def test_a_leaders_status_carries_next_and_match_of_each_follower(tmp_path):
    """Figure 2's nextIndex[] and matchIndex[] as the admin status answers
    them (`followers`), beside the older `progress` (match only)."""
    net = Network()
    leader = net.elect(1)
    swarm = SimpleNamespace(frame=7, initialized=True, formation=[], agents=[], errors=lambda: [])
    machine = SimpleNamespace(swarm=swarm)
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node), address="127.0.0.1:4321")
    tel = Telemetry(1, Settings(), tmp_path, leader, machine, peers, started=0.0)
    net.isolate(3)
    leader.propose(b"x")  # node 2 gets it; node 3, cut off, does not
    net.flush()
    net.deliver_all()
    status = tel.status(followers=True)
    assert "followers" not in tel.status()  # only when asked: the supervisor polls the leader ten times a second
    tel.close()
    last = leader.log.last_index
    assert status["followers"]["2"] == {"next": last + 1, "match": last, "mode": "replicate"}
    three = status["followers"]["3"]
    assert three["match"] < last and three["next"] <= last + 1
    assert status["progress"] == {"2": last, "3": three["match"]}


def test_what_a_stopping_node_held_back_is_told_before_its_stop_row(tmp_path):
    """A node's last row is its `stop` (the run's checks read it so): rows
    held back by the limit are told before it."""
    from rafting.agent.raft_rows import BURST

    net = Network()
    t = _telemetry(tmp_path, net.nodes[1])
    t.observed([VoteCast(2 + n, 5, False, True) for n in range(BURST + 5)])
    t.stopping(0)
    t.observed([VoteCast(9, 6, False, True)])  # the transport still steps messages while the node closes
    t.close()
    rows = [(e.type, e.detail) for e in read_events(tmp_path / "1" / "events.csv")]
    assert [k for k, _ in rows] == ["vote"] * (BURST + 1) + ["stop"]
    assert rows[BURST][1].startswith("5 more vote rows within")


def test_the_stepdown_row_says_why_the_leader_stepped_down(tmp_path):
    from rafting.raft import AppendEntries

    net = Network()
    net.elect(1)
    t = _telemetry(tmp_path, net.nodes[1])
    net.drivers[1].events = t
    t.observe()  # it leads
    net.step(1, 3, AppendEntries(5, 3, 1, 0, (), 0))  # a leader of term 5 deposes it
    t.observe()
    t.close()
    [row] = [e for e in read_events(tmp_path / "1" / "events.csv") if e.type == "stepdown"]
    assert (row.detail, row.term) == ("node 3 is in a later term, 5", 5)
