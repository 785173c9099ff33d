"""The supervisor's voter-keeping policy (cluster/voters.py) and the `voters`
setting: a bounded voting set is kept at its size by promoting the most
caught-up live learner first and only then demoting the dead voter, one
single-server change at a time (thesis §4.1)."""

import pytest

from cluster.voters import GRACE_S, View, plan, target_size
from rafting.settings import ClusterSettings, Settings, SettingsError

V, L = frozenset({0, 1, 2, 3, 4}), frozenset(range(5, 10))
MATCH = {n: 100 for n in range(1, 10)} | {7: 120, 8: 120, 9: 90}


def view(down=None, voters=V, learners=L, pending=False, now=100.0, leader=0, joining=()):
    return View(voters, learners, MATCH, dict(down or {}), now, leader, pending, frozenset(joining))


def test_a_healthy_voting_set_is_left_alone():
    assert plan(view(), 5) is None


def test_a_voter_down_less_than_the_grace_is_not_replaced():
    assert plan(view({3: 100.0 - GRACE_S / 2}), 5) is None


def test_a_voter_down_past_the_grace_is_replaced_by_the_most_caught_up_live_learner():
    change = plan(view({3: 100.0 - GRACE_S, 7: 50.0}), 5)  # 7 and 8 lead; 7 is down
    assert (change.op, change.node) == ("promote", 8)
    assert "voter 3 down" in change.detail


def test_promote_first_then_demote_the_dead_voter():
    after_promotion = view({3: 90.0}, voters=V | {8}, learners=L - {8})
    change = plan(after_promotion, 5)
    assert (change.op, change.node) == ("demote", 3)
    done = view({3: 90.0}, voters=(V | {8}) - {3}, learners=(L - {8}) | {3})
    assert plan(done, 5) is None  # a demoted voter that stays down is just a learner that is down


def test_one_change_at_a_time():
    assert plan(view({3: 0.0}, pending=True), 5) is None
    assert plan(view({3: 0.0}, voters=V | {8}, learners=L - {8}, pending=True), 5) is None


def test_a_removed_voter_is_replaced_at_once():
    change = plan(view(voters=V - {2}), 5)
    assert (change.op, change.node) == ("promote", 7)


def test_the_leader_is_never_counted_down_and_no_learner_means_no_change():
    assert plan(view({0: 0.0}), 5) is None  # the leader answers its own status: it is up
    assert plan(view({3: 0.0}, learners=frozenset()), 5) is None
    assert plan(view({3: 0.0}, learners=frozenset({6}), ), 5).node == 6


def test_a_joining_node_is_left_to_the_join_and_down_learners_are_never_promoted():
    assert plan(view(voters=V - {2}, learners=frozenset({5}), joining={5}), 5) is None
    assert plan(view({5: 0.0}, voters=V - {2}, learners=frozenset({5})), 5) is None


def test_two_dead_voters_are_replaced_one_change_after_another():
    down = {3: 0.0, 4: 0.0}
    first = plan(view(down), 5)
    assert first.op == "promote"
    second = plan(view(down, voters=V | {first.node}, learners=L - {first.node}), 5)
    assert second.op == "promote" and second.node != first.node
    both = V | {first.node, second.node}
    third = plan(view(down, voters=both, learners=L - both), 5)
    assert (third.op, third.node) == ("demote", 3)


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
