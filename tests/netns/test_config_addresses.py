"""A configuration entry carries the addresses of nodes that joined from
other hosts (Raft §6: the configuration travels in the log), on the wire, in
the log and in snapshots; a configuration without them keeps its old bytes."""

from __future__ import annotations

import msgpack
import pytest

from rafting.raft import ClusterConfig
from rafting.raft.codec import CodecError, decode_config_bytes, encode_config_bytes
from rafting.raft.messages import Snapshot, SnapshotMeta
from rafting.storage import snapshot as snapshot_file
from tests.raft.harness import Network

WITH = ClusterConfig(frozenset({0, 1, 2}), frozenset({5}), ((5, "198.18.3.6:4321"),))


def test_config_addresses_round_trip_through_the_codec():
    assert decode_config_bytes(encode_config_bytes(WITH)) == WITH


def test_config_without_addresses_keeps_the_old_two_item_encoding():
    plain = ClusterConfig(frozenset({0, 1}), frozenset({2}))
    assert msgpack.unpackb(encode_config_bytes(plain)) == [[0, 1], [2]]
    assert decode_config_bytes(msgpack.packb([[0, 1], [2]])) == plain


@pytest.mark.parametrize("bad", [[[0], [], [[1, 2]]], [[0], [], [[1]]], [[0], [], [["x", "a:1"]]], [[0], [], 3]])
def test_malformed_addresses_are_refused(bad):
    with pytest.raises(CodecError):
        decode_config_bytes(msgpack.packb(bad))


def test_add_learner_puts_the_address_in_the_config_entry_and_later_changes_keep_it():
    net = Network((1, 2, 3))
    leader = net.elect(1)
    leader.add_learner(5, "198.18.3.6:4321")
    to_members = lambda e: e.dst != 5  # noqa: E731 -- node 5 never runs here: only the configuration matters
    net.deliver_all(to_members)
    net.tick(1, net.settings.heartbeat_ticks)
    net.deliver_all(to_members)
    for node in net.nodes.values():  # every member learnt it from the log
        assert node.config.address_of(5) == "198.18.3.6:4321"
    leader.promote(5)
    assert leader.config.voters == {1, 2, 3, 5} and leader.config.address_of(5) == "198.18.3.6:4321"
    removed = leader.config.changed(leader.config.voters - {5}, leader.config.learners)
    assert removed.addresses == ()  # a member removed takes its address with it


def test_snapshot_file_carries_config_addresses_and_reads_old_files(tmp_path):
    snap = Snapshot(SnapshotMeta(7, 3, WITH), b"state")
    back = snapshot_file.decode(tmp_path, memoryview(snapshot_file.encode(snap)))
    assert back == snap
    plain = Snapshot(SnapshotMeta(7, 3, ClusterConfig(frozenset({1, 2}))), b"state")
    old_bytes = snapshot_file._FIXED.pack(7, 3, 2, 0) + b"\x01" + b"\0" * 7 + b"\x02" + b"\0" * 7 + b"state"
    assert snapshot_file.encode(plain) == old_bytes  # unchanged format without addresses
    assert snapshot_file.decode(tmp_path, memoryview(old_bytes)) == plain
