"""What is said of a node that abstains from elections after its storage
lost synced records (the rule and its proof: rafting/raft/lost_tail.py).

The node says it in its status (`rafting-cluster status`'s why column), its
events.csv and its log; the CLI says it when a majority abstains and when it
names the risk of ending an abstention by hand (`rafting-cluster
forget-lost-tail`, `rafting-node --forget-lost-tail`).  Words only, in one
place, so that the node and the CLI never tell two stories -- and light, so
the CLI does not import the node to say them.
"""

from __future__ import annotations

RISK = ("an entry this node acknowledged may have been committed and exist nowhere else; voting again, "
        "it can help elect a leader that lacks it, and that committed entry is then lost for good")
"""What ending an abstention by hand risks (RaftNode.forget_lost_tail)."""

FORGET_FLAG = "--yes-i-accept-losing-committed-entries"
"""What `rafting-cluster forget-lost-tail` must be given: the risk, in the operator's own words."""


def waits_for(lost_term: int, lost_index: int) -> str:
    """What ends the abstention by itself: a leader's log through the last
    index it had synced (S), or -- when storage could not tell S -- a leader
    of a later term than the one in which it lost them (R)."""
    if lost_index:
        return f"a leader's log through index {lost_index}"
    return f"a leader of a term after {lost_term}"


def describe(lost_term: int, lost_index: int) -> str:
    """e.g. "lost synced entries in term 3; waits for a leader's log through index 812"."""
    return f"lost synced entries in term {lost_term}; waits for {waits_for(lost_term, lost_index)}"


def ended(lost_term: int, lost_index: int, leader: int | None, term: int) -> str:
    """The abstention ended by itself: the core found the node's log matching
    its leader's far enough (either of lost_tail.py's two rules; which one,
    the agent cannot tell, so neither is claimed)."""
    who = f"leader {leader}" if leader is not None else "the leader"
    reached = f"; its lost log reached index {lost_index}" if lost_index else ""
    return (f"ended: caught up with {who} of term {term} (lost in term {lost_term}{reached}); "
            "it holds again every entry it may have acknowledged")


def forgotten(lost_term: int, lost_index: int, by: str) -> str:
    """The abstention was ended by hand (`by`: the admin request, the node option)."""
    return (f"forgotten by the operator ({by}): it had lost synced entries in term {lost_term} and waited for "
            f"{waits_for(lost_term, lost_index)}; the risk taken: {RISK}")
