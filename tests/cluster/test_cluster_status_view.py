"""`rafting-cluster status` shows the leader's nextIndex and matchIndex of
each follower (issue 20 item 5): the leader's row keeps them all as
`followers`, each follower's row its own (`next_index`, `match_index`,
`replication`), and the table a `next/match` column."""

from __future__ import annotations

from cluster.status import ROW_KEYS, table, with_leaders_view


def _row(node: int, **fields) -> dict:
    return dict.fromkeys(ROW_KEYS) | {"id": node, "address": f"127.0.0.1:{4321 + node}", "state": "running",
                                      "alive": True} | fields


def test_each_follower_gets_what_the_leader_of_the_latest_term_holds_for_it():
    old = {"1": {"next": 5, "match": 4, "mode": "replicate"}}  # a deposed leader that still answers
    new = {"0": {"next": 41, "match": 40, "mode": "replicate"}, "2": {"next": 13, "match": 12, "mode": "probe"}}
    rows = with_leaders_view([_row(0, role="leader", term=2, followers=old), _row(1, role="leader", term=3,
                              followers=new), _row(2, role="follower", term=3), _row(3, state="exited")])
    assert [(r["next_index"], r["match_index"], r["replication"]) for r in rows] == [
        (41, 40, "replicate"), (None, None, None), (13, 12, "probe"), (None, None, None)]


def test_without_a_leader_no_row_claims_a_view():
    rows = with_leaders_view([_row(0, role="candidate", term=4, followers={}), _row(1, role="follower")])
    assert all(r["next_index"] is None for r in rows)


def test_the_table_shows_next_slash_match_under_its_header():
    rows = with_leaders_view([_row(0, role="leader", term=3, followers={"1": {"next": 130, "match": 129,
                                                                                "mode": "replicate"}}),
                              _row(1, role="follower", term=3)])
    header, leader, follower, _ = table(rows).splitlines()
    end = header.index("next/match") + len("next/match")
    assert follower[end - len("130/129"):end] == "130/129"
    assert leader[end - 1:end] == "-"
