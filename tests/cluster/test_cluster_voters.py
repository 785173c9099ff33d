"""The supervisor's voter-keeping policy (cluster/supervisor/voters.py) and the `voters`
setting: a bounded voting set is kept at its size by demoting the dead voter
first and only then promoting the most caught-up live learner -- one that
is caught up -- one single-server change at a time (thesis §4.1), none of
them depending on the promotee."""

import dataclasses

import pytest

from cluster.supervisor.voters import GRACE_S, View, VoterKeeper, grace_s, plan, target_size
from rafting.settings import ClusterSettings, Settings, SettingsError

V, L = frozenset({0, 1, 2, 3, 4}), frozenset(range(5, 10))
MATCH = {n: 100 for n in range(1, 10)} | {7: 120, 8: 120, 9: 90}
COMMIT = 120


def view(down=None, voters=V, learners=L, pending=False, now=100.0, leader=0, joining=(), match=None,
         caught_up=95):
    return View(voters, learners, MATCH if match is None else match, dict(down or {}), now, leader, pending,
                frozenset(joining), COMMIT, caught_up)


def quorum(n: int) -> int:
    return n // 2 + 1


def test_a_healthy_voting_set_is_left_alone():
    assert plan(view(), 5) is None


def test_a_voter_down_less_than_the_grace_is_not_replaced():
    assert plan(view({3: 100.0 - GRACE_S / 2}), 5) is None


def test_a_dead_voter_is_demoted_before_any_learner_is_promoted():
    """Promoting first, with 2 of 5 voters down, made 6 voters (quorum 4) out of 4 live nodes: the
    promotee -- possibly lagging, at nice 19 -- was needed for every commit, the next change's too."""
    change = plan(view({3: 100.0 - GRACE_S, 4: 100.0 - GRACE_S}), 5)
    assert (change.op, change.node) == ("demote", 3)
    assert "down for" in change.detail


def test_then_the_most_caught_up_live_learner_is_promoted():
    after = view({3: 90.0, 7: 50.0}, voters=V - {3}, learners=L | {3})  # 7 and 8 lead; 7 is down
    change = plan(after, 5)
    assert (change.op, change.node) == ("promote", 8)
    done = view({3: 90.0, 7: 50.0}, voters=(V - {3}) | {8}, learners=(L | {3}) - {8})
    assert plan(done, 5) is None  # a demoted voter that stays down is just a learner that is down


def test_with_two_of_five_voters_down_no_change_ever_needs_the_promotee():
    voters, learners, down = set(V), set(L), {3: 0.0, 4: 0.0}
    changes = []
    while (change := plan(view(down, frozenset(voters), frozenset(learners)), 5)) is not None:
        changes.append((change.op, change.node))
        live_old = len(voters - set(down))  # the voters that are up, the promotee not counted
        if change.op == "demote":
            voters.discard(change.node), learners.add(change.node)
        else:
            voters.add(change.node), learners.discard(change.node)
        assert live_old >= quorum(len(voters)), f"{changes}: the new configuration needs the promotee"
    assert changes == [("demote", 3), ("demote", 4), ("promote", 7), ("promote", 8)]
    assert len(voters) == 5 and not voters & set(down)


def test_a_learner_behind_the_commit_index_is_never_promoted():
    behind = {n: 40 for n in range(1, 10)}  # every learner far behind the commit (120) and its bound (95)
    assert plan(view(voters=V - {2}, match=behind), 5) is None
    assert plan(view({3: 0.0}, match=behind), 5) is None  # and no demotion without a learner to promote
    change = plan(view(voters=V - {2}, match=behind | {6: 95}), 5)  # 6 holds what was committed a moment ago
    assert (change.op, change.node) == ("promote", 6)


def test_no_promotion_while_the_live_voters_alone_would_not_be_a_majority_of_the_larger_set():
    three = frozenset({0, 1, 2})
    assert plan(view({2: 99.9}, voters=three, learners=L), 5) is None  # 2 of 3 up: 4 voters would need 3
    assert plan(view(voters=three, learners=L), 5).op == "promote"  # 3 of 3 up: 3 of 4 will do


def test_one_change_at_a_time():
    assert plan(view({3: 0.0}, pending=True), 5) is None
    assert plan(view({3: 0.0}, voters=V - {3}, learners=L | {3}, pending=True), 5) is None


def test_a_removed_voter_is_replaced_at_once():
    change = plan(view(voters=V - {2}), 5)
    assert (change.op, change.node) == ("promote", 7)


def test_the_leader_is_never_counted_down_and_no_learner_means_no_change():
    assert plan(view({0: 0.0}), 5) is None  # the leader answers its own status: it is up
    assert plan(view({3: 0.0}, learners=frozenset()), 5) is None  # a small swarm keeps its voters
    assert plan(view({3: 0.0}, learners=frozenset({6})), 5).node == 3  # demoted: 6 will take its place
    assert plan(view({3: 0.0}, voters=V - {3}, learners=frozenset({6, 3})), 5).node == 6


def test_a_joining_node_is_left_to_the_join_and_down_learners_are_never_promoted():
    assert plan(view(voters=V - {2}, learners=frozenset({5}), joining={5}), 5) is None
    assert plan(view({5: 0.0}, voters=V - {2}, learners=frozenset({5})), 5) is None


def test_the_grace_follows_the_raft_timing():
    """As the learner silence bound does (rafting/agent/telemetry.py): with slow timing a voter is
    named silent later and a restart takes longer to be heard, so a fixed second churned voters."""
    base = Settings()
    slow = dataclasses.replace(base, raft=dataclasses.replace(base.raft, election_min_ms=1500.0,
                                                               election_max_ms=3000.0))
    assert grace_s(base.raft) == GRACE_S
    assert grace_s(slow.raft) == 9.0 and VoterKeeper.for_settings(slow).grace == 9.0


def test_the_caught_up_bound_is_the_commit_index_a_moment_ago():
    keeper = VoterKeeper(5)
    assert keeper._caught_up(100.0, 10) == 10  # no older sample yet: the strictest bound
    for t, commit in ((100.2, 12), (100.4, 14), (100.6, 16), (100.8, 18)):
        bound = keeper._caught_up(t, commit)
    assert bound == 12  # what was committed at 100.2, 0.5 s or more before 100.8


def test_the_target_size_is_the_setting_or_every_member_up_to_five():
    assert [target_size(0, n) for n in (1, 3, 4, 5, 6, 100)] == [1, 3, 4, 5, 5, 5]
    assert target_size(3, 30) == 3


@pytest.mark.parametrize("agents,expected", [(1, 1), (3, 3), (4, 4), (5, 5), (6, 5), (100, 5)])
def test_the_default_voting_set_is_every_agent_up_to_five(agents, expected):
    s = ClusterSettings(agents=agents)
    s.validate()
    assert s.voting_set() == expected


@pytest.mark.parametrize("agents,voters,message", [(5, 4, "odd"), (30, 2, "odd"), (3, 5, "1..agents"),
                                                   (5, -1, "1..agents")])
def test_voters_must_be_odd_and_at_most_the_agents(agents, voters, message):
    with pytest.raises(SettingsError, match=message):
        ClusterSettings(agents=agents, voters=voters).validate()


def test_voters_is_read_from_toml_and_written_back():
    s = Settings.from_dict({"cluster": {"agents": 30, "voters": 3}}).validate()
    assert s.cluster.voting_set() == 3
    assert "voters = 3" in s.to_toml()
    with pytest.raises(SettingsError, match="voters"):
        Settings.from_dict({"cluster": {"agents": 30, "voters": "3"}})
