"""§6 The configuration travels in the log: a CONFIG entry's bytes are the
core's own (rafting/raft/codec.py, no msgpack import), and they are exactly
the msgpack bytes every earlier release wrote -- so data directories and
peers of those releases still read alike."""

import random

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rafting.raft import ClusterConfig, Entry, EntryKind, HardState, RaftNode, RaftSettings
from rafting.raft.codec import CodecError, decode_config, decode_config_bytes, encode_config, encode_config_bytes

ids = st.integers(0, 2**63 - 1)
addresses = st.dictionaries(ids, st.text(min_size=1, max_size=24), max_size=4)
configs = st.builds(
    lambda v, l, a: ClusterConfig(frozenset(v), frozenset(l), tuple(sorted(a.items()))),
    st.frozensets(ids, max_size=18), st.frozensets(ids, max_size=4), addresses)

# Written by the msgpack-based codec of earlier releases (msgpack.packb of
# the lists), copied here as bytes: what an old data directory holds.
OLD_WITH_ADDRESS = bytes.fromhex("93930001029105919205af3139382e31382e332e363a34333231")
OLD_LARGE_IDS = bytes.fromhex("9296010203cd012cce00011170cf000001000000000090")


def test_an_old_config_entry_with_an_address_still_decodes():
    assert decode_config_bytes(OLD_WITH_ADDRESS) == ClusterConfig(
        frozenset({0, 1, 2}), frozenset({5}), ((5, "198.18.3.6:4321"),))


def test_an_old_config_entry_with_large_ids_still_decodes_and_encodes_the_same():
    config = ClusterConfig(frozenset({1, 2, 3, 300, 70000, 2**40}))
    assert decode_config_bytes(OLD_LARGE_IDS) == config
    assert encode_config_bytes(config) == OLD_LARGE_IDS


def test_a_node_restarted_from_an_old_config_entry_takes_that_membership():
    entries = [Entry(1, 0, EntryKind.CONFIG, OLD_WITH_ADDRESS)]
    node = RaftNode(0, RaftSettings(), random.Random(1), initial_config=ClusterConfig(frozenset()),
                    hard_state=HardState(1, None), entries=entries)
    assert node.config.voters == {0, 1, 2} and node.config.address_of(5) == "198.18.3.6:4321"


@settings(max_examples=100, deadline=None)
@given(configs)
def test_config_bytes_equal_what_msgpack_writes(config):
    data = encode_config_bytes(config)
    assert data == msgpack.packb(encode_config(config))
    assert decode_config_bytes(data) == config


values = st.recursive(
    st.integers(-2**63, 2**64 - 1) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=18), max_leaves=24)


@settings(max_examples=100, deadline=None)
@given(values)
def test_every_integer_string_and_array_form_is_msgpacks(value):
    from rafting.raft.codec import _Reader, _write
    out = bytearray()
    _write(value, out)
    assert bytes(out) == msgpack.packb(value)
    reader = _Reader(bytes(out), max_depth=100)
    assert reader.value(0) == value and reader.pos == len(out)


BOUNDARIES = [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1, 2**64 - 1,
              -1, -32, -33, -128, -129, -32768, -32769, -2**31, -2**31 - 1, -2**63]


@pytest.mark.parametrize("value", BOUNDARIES)
def test_integers_at_every_form_boundary_are_written_as_msgpack_writes_them(value):
    from rafting.raft.codec import _Reader, _write
    out = bytearray()
    _write([value], out)
    assert bytes(out) == msgpack.packb([value])
    assert _Reader(bytes(out)).value(0) == [value]


@pytest.mark.parametrize("n", [15, 16, 65535, 65536])
def test_long_arrays_and_strings_take_msgpacks_forms(n):
    from rafting.raft.codec import _write
    for value in ([7] * n, "a" * n, "a" * (n // 300 + 31)):
        out = bytearray()
        _write(value, out)
        assert bytes(out) == msgpack.packb(value)


@pytest.mark.parametrize("data, reason", [
    (b"", "truncated"),
    (OLD_WITH_ADDRESS[:-1], "truncated"),
    (OLD_WITH_ADDRESS + b"\x00", "after it"),
    (msgpack.packb([[0], [], [[[[1]]]]]), "too deep"),
    (msgpack.packb([[None], []]), "unexpected msgpack type 0xc0"),
    (msgpack.packb([[0], [b"x"]]), "unexpected msgpack type 0xc4"),
    (msgpack.packb([[-1], []]), "non-negative"),
    (msgpack.packb([[0], [], [[1, ""]]]), "host:port"),
    (msgpack.packb({"voters": [0]}), "unexpected msgpack type 0x81"),
    (b"\xdd\xff\xff\xff\xff", "truncated"),
    (b"\x92\x91\xa1\xff\x90", "not UTF-8"),
])
def test_a_malformed_config_entry_is_refused_with_a_reason(data, reason):
    with pytest.raises(CodecError, match=reason):
        decode_config_bytes(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=60))
def test_random_bytes_give_a_config_or_codec_error_and_agree_with_msgpack(data):
    try:
        config = decode_config_bytes(data)
    except CodecError:
        return
    # Whatever the core accepts, msgpack reads as the same configuration.
    assert decode_config(msgpack.unpackb(data)) == config
