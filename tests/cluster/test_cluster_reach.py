"""Who hears whom (cluster/supervisor/reach.py): one fault state, replaced whole by each
verb, the same whatever mechanism carries it out."""

from cluster.supervisor.reach import Reach, not_applied


def test_a_cut_blocks_exactly_the_other_side_in_both_directions():
    reach, nodes = Reach.cut({0, 1}), range(5)
    assert reach.blocked(0, nodes) == {2, 3, 4} and reach.blocked(1, nodes) == {2, 3, 4}
    assert all(reach.blocked(n, nodes) == {0, 1} for n in (2, 3, 4))
    assert reach.groups(nodes) == [[0, 1], [2, 3, 4]]
    assert reach.describe(nodes) == "[0, 1] | [2, 3, 4]"


def test_a_node_started_later_is_with_the_rest_and_the_cut_drops_it():
    reach = Reach.cut({0})
    assert reach.blocked(5, range(6)) == {0} and 5 in reach.blocked(0, range(6))
    assert reach.groups(range(6)) == [[0], [1, 2, 3, 4, 5]]


def test_a_new_cut_replaces_the_old_one_and_heal_is_everyone_together():
    isolated = Reach.cut({2})
    replaced = Reach.cut({0})  # `isolate 2`, then `partition 0`: node 2 is back with 1
    assert replaced.blocked(2, range(3)) == {0} and replaced.blocked(1, range(3)) == {0}
    assert isolated != replaced
    assert Reach.cut(()) == Reach() and Reach().healed
    assert Reach().groups(range(3)) == [[0, 1, 2]] and all(not Reach().blocked(n, range(3)) for n in range(3))


def test_the_nodes_that_did_not_apply_it_are_named_in_order():
    assert not_applied({3: "paused", 1: "no answer"}) == \
        "node 1 did not apply it: no answer; node 3 did not apply it: paused"
