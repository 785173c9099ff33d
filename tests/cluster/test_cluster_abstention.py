"""Issue 16 item 2, the operator's side in `rafting-cluster`: `status` names
an abstaining node's lost term and what it waits for in its why column; when
no leader is known and a majority of the voters abstain, `status` and the
supervisor say so loudly, with the way out; and `forget-lost-tail` refuses
without the flag that accepts its risk, and fails with the reason when the
node cannot be reached."""

from __future__ import annotations

import logging

import pytest

from cluster import status
from cluster.cli import main
from cluster.ports import free_base_port
from rafting.abstention import FORGET_FLAG, RISK
from tests.cluster.synthetic import Process, build_run, supervisor_of


def _st(node: int, role: str = "follower", lost: int = 0, index: int = 0, term: int = 4) -> dict:
    """A node's status answer, as far as these tests look."""
    st = {"id": node, "role": role, "term": term, "leader": None, "voters": [0, 1, 2], "config_index": 1,
          "lost_tail_term": lost, "lost_tail_index": index, "commit": 7, "applied": 7, "frame": 5}
    if lost:
        st["abstains"] = f"lost synced entries in term {lost}; waits for ..."
    return st


class _FakeClient:
    """cluster.status's AdminClient, answering from `answers` by port."""

    answers: dict[int, dict] = {}

    def __init__(self, addr, cluster_id, token, timeout) -> None:
        self.port = addr[1]

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        return False

    async def request(self, request):
        return self.answers[self.port]


@pytest.fixture
def three(tmp_path, monkeypatch):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=1)
    monkeypatch.setattr(status, "AdminClient", _FakeClient)

    def rows(*answers: dict) -> list[dict]:
        _FakeClient.answers = {4321 + st["id"]: st for st in answers}
        return status.snapshot(run, {st["id"]: ("127.0.0.1", 4321 + st["id"]) for st in answers}, "c", "t")

    return rows


def test_status_why_names_an_abstaining_nodes_lost_term_and_what_it_waits_for(three):
    rows = three(_st(0, "leader"), _st(1, lost=3, index=812), _st(2))
    assert [r.get("why") for r in rows] == [None, "abstains: lost synced entries in term 3; waits for ...", None]
    assert rows[1]["lost_tail_term"] == 3 and rows[1]["lost_tail_index"] == 812  # in --json too
    assert "abstains: lost synced entries in term 3" in status.table(rows)
    assert "WARNING" not in status.table(rows)  # a leader: nothing is blocked


def test_a_majority_of_abstaining_voters_and_no_leader_is_a_warning_naming_them_and_the_way_out(three):
    rows = three(_st(0, lost=3), _st(1, lost=3), _st(2))
    text = status.table(rows)
    warning = text.splitlines()[-1]
    assert warning.startswith("WARNING: no leader, and a majority of the voters abstain (nodes 0, 1)")
    assert "grant no vote, so no election can succeed" in warning  # neither knows how far its log reached
    assert f"rafting-cluster forget-lost-tail ID {FORGET_FLAG}" in warning and RISK in warning


def test_abstainers_that_know_their_lost_log_are_said_to_vote_for_a_log_that_reaches_it():
    warning = status.abstention_warning([_st(0, lost=3, index=40), _st(1, lost=3), _st(2)])
    assert "vote only for a candidate whose log reaches the one they lost" in warning


def test_a_minority_abstaining_or_a_known_leader_is_no_warning():
    assert status.abstention_warning([_st(0, lost=3), _st(1), _st(2)]) is None
    assert status.abstention_warning([_st(0, lost=3), _st(1, lost=3), _st(2, "leader")]) is None
    assert status.abstention_warning([]) is None
    learner = _st(3, lost=3) | {"voters": [0, 1, 2]}  # not a voter: it counts for nothing
    assert status.abstention_warning([_st(0, lost=3), learner, _st(1), _st(2)]) is None


def test_the_supervisor_warns_once_and_marks_the_live_line_while_abstention_blocks_elections(
        tmp_path, capsys, caplog):
    from cluster.supervisor.supervisor import NodeProc

    sup = supervisor_of(tmp_path / "run", live=True)
    sup.nodes = {n: NodeProc(n, Process(), status=_st(n, lost=3 if n < 2 else 0)) for n in range(3)}
    with caplog.at_level(logging.INFO, logger="cluster.supervisor.watch"):
        sup._learn_leader()
        sup._learn_leader()  # the same state: no second warning
        sup._print_status()
        assert "ABSTAINING: 0, 1 (see status)" in capsys.readouterr().out
        warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1 and "majority of the voters abstain (nodes 0, 1)" in warnings[0].getMessage()
        sup.nodes[0].status = _st(0, "leader")
        sup._learn_leader()
        sup._last_line = 0.0
        sup._print_status()
        assert "ABSTAINING" not in capsys.readouterr().out
    assert "no longer blocks elections" in caplog.text
    sup.events.close()


def call(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_forget_lost_tail_without_the_flag_refuses_and_names_the_risk(capsys, tmp_path):
    code, out, err = call(capsys, "forget-lost-tail", "1", "--run-dir", tmp_path)
    assert code == 1 and out == ""
    assert RISK in err and FORGET_FLAG in err


def test_forget_lost_tail_of_a_node_that_does_not_answer_fails_with_the_reason(capsys, tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=1)
    (run.path / "token").write_text("t\n")
    port = free_base_port("127.0.0.1", 1)  # nothing listens there
    (run.node_dir(1) / "address").write_text(f"127.0.0.1:{port}\n")
    code, _, err = call(capsys, "forget-lost-tail", "1", FORGET_FLAG, "--run-dir", run.path)
    assert code == 1
    assert f"node 1 at 127.0.0.1:{port} cannot be reached" in err and "--forget-lost-tail" in err
    code, _, err = call(capsys, "forget-lost-tail", "7", FORGET_FLAG, "--run-dir", run.path)
    assert code == 2 and "no node 7" in err
