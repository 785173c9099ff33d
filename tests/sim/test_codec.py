"""The wire codec: every message round-trips; anything else is one declared error."""

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rafting.raft import (
    AppendEntries, AppendEntriesResponse, ClusterConfig, Entry, EntryKind, InstallSnapshot,
    InstallSnapshotResponse, RequestVote, RequestVoteResponse, TimeoutNow,
)
from rafting.raft.codec import decode_config_bytes, encode_config_bytes
from rafting.raft_wire import CodecError, decode, encode

ids = st.integers(0, 2**63 - 1)
small = st.integers(0, 10**6)
configs = st.builds(ClusterConfig, st.frozensets(small, max_size=7), st.frozensets(small, max_size=3))
entries = st.builds(Entry, small, small, st.sampled_from(EntryKind), st.binary(max_size=64))
messages = st.one_of(
    st.builds(RequestVote, ids, ids, ids, ids, st.booleans(), st.booleans()),
    st.builds(RequestVoteResponse, ids, st.booleans(), st.booleans()),
    st.builds(AppendEntries, ids, ids, ids, ids, st.lists(entries, max_size=5).map(tuple), ids),
    st.builds(AppendEntriesResponse, ids, st.booleans(), ids, ids, ids),
    st.builds(InstallSnapshot, ids, ids, ids, ids, configs, ids, st.binary(max_size=64), st.booleans()),
    st.builds(InstallSnapshotResponse, ids, ids, ids),
    st.builds(TimeoutNow, ids, ids),
)


@given(messages)
def test_every_message_round_trips(message):
    assert decode(encode(message)) == message


@given(configs)
def test_a_configuration_round_trips_as_entry_data(config):
    assert decode_config_bytes(encode_config_bytes(config)) == config


@settings(max_examples=500)
@given(st.binary(max_size=200))
def test_random_bytes_give_only_codec_error(data):
    try:
        decode(data)
    except CodecError:
        pass


@settings(max_examples=300)
@given(messages, st.data())
def test_a_mangled_message_gives_only_codec_error(message, data):
    obj = msgpack.unpackb(encode(message))
    pos = data.draw(st.integers(0, len(obj) - 1))
    obj[pos] = data.draw(st.one_of(st.none(), st.text(max_size=3), st.integers(-5, 5), st.lists(st.integers(-2**63, 2**64 - 1), max_size=2)))
    try:
        decode(msgpack.packb(obj))
    except CodecError:
        pass


@pytest.mark.parametrize("payload, reason", [
    (msgpack.packb([99, 1]), "unknown message tag"),
    (msgpack.packb([7, 1]), "expected 2 fields"),
    (msgpack.packb([7, -1, 2]), "non-negative integer"),
    (msgpack.packb({"a": 1}), "non-empty msgpack array"),
    (b"\xc1", "not msgpack"),
    (msgpack.packb([3, 1, 1, 0, 0, [[1, 1, 9, b""]], 0]), "unknown kind"),
])
def test_malformed_messages_name_the_reason(payload, reason):
    with pytest.raises(CodecError, match=reason):
        decode(payload)


def _fields_by_name(message):
    """The wire form as it was first written (before the per-class tables):
    each field by name; a configuration as the core's lists, entries as lists."""
    import dataclasses

    from rafting.raft.codec import encode_config
    tag = {RequestVote: 1, RequestVoteResponse: 2, AppendEntries: 3, AppendEntriesResponse: 4, InstallSnapshot: 5,
           InstallSnapshotResponse: 6, TimeoutNow: 7}[type(message)]
    out = [tag]
    for f in dataclasses.fields(message):
        value = getattr(message, f.name)
        if isinstance(value, ClusterConfig):
            value = encode_config(value)
        elif isinstance(value, tuple):
            value = [[e.index, e.term, int(e.kind), e.data] for e in value]
        out.append(value)
    return msgpack.packb(out, use_bin_type=True)


@given(messages)
def test_every_message_keeps_its_bytes_field_by_field(message):
    assert encode(message) == _fields_by_name(message)
