"""The chaos admin ops a node serves (rafting/agent/admin.py): `partition`
gives the whole set of peers to drop, replacing the one before (issue 17
item 1: it used to add to it), and a numbered request older than one
applied is not applied (item 2: a request that waited out a SIGSTOP in its
socket must not undo the one the supervisor sent after it)."""

from __future__ import annotations

import pytest



@pytest.fixture
def node(open_agent):
    return open_agent(0, "--agents", "3")


def test_a_partition_replaces_the_block_set_and_says_what_the_node_holds(node):
    assert node.admin.op_partition({"peers": [2]})["blocked"] == [2]
    assert node.admin.op_partition({"peers": [1]})["blocked"] == [1]  # not [1, 2]
    assert node.net.blocked == {1}
    assert node.admin.op_status({})["blocked"] == [1]
    assert node.admin.op_heal({})["blocked"] == [] and not node.net.blocked


def test_a_numbered_request_older_than_one_applied_is_not_applied(node):
    assert node.admin.op_partition({"peers": [1, 2], "epoch": 7})["blocked"] == [1, 2]
    stale = node.admin.op_heal({"epoch": 6})  # sent before the partition, arrived after it
    assert stale["blocked"] == [1, 2] and stale["epoch"] == 7
    assert node.admin.op_heal({"epoch": 8})["blocked"] == []
    assert node.admin.op_partition({"peers": [2], "epoch": 7})["blocked"] == []
