"""The handshake: both sides prove the token over both nonces and both
identities; a wrong token, cluster id, version or a malformed frame fails
with HandshakeError only, whatever the bytes."""

import asyncio

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from rafting.net import HandshakeError
from rafting.net.connection import Connection
from rafting.net.framing import FrameDecoder, encode_frame
from rafting.net.handshake import (NONCE_SIZE, WRONG_TOKEN, Hello, client_handshake, decode,
                                   server_handshake)

from net_helpers import CLUSTER, TOKEN, run

pytestmark = pytest.mark.timeout(60)


class MemoryChannel:
    """One end of an in-memory frame link (frames, not bytes)."""

    def __init__(self):
        self.inbox: asyncio.Queue = asyncio.Queue()
        self.other: "MemoryChannel | None" = None

    async def read_frame(self):
        return await self.inbox.get()

    def write_frame(self, payload):
        self.other.inbox.put_nowait(payload)

    async def drain(self):
        pass

    @staticmethod
    def pair():
        a, b = MemoryChannel(), MemoryChannel()
        a.other, b.other = b, a
        return a, b


async def dialog(*, server_token=TOKEN, client_token=TOKEN, server_cluster=CLUSTER,
                 client_cluster=CLUSTER, role="peer", client_node=2, server_node=1,
                 admin_allowed=True, expect_node=None):
    c, s = MemoryChannel.pair()
    results = await asyncio.gather(
        server_handshake(s, cluster_id=server_cluster, token=server_token, node_id=server_node,
                         admin_allowed=admin_allowed),
        client_handshake(c, cluster_id=client_cluster, token=client_token, role=role,
                         node_id=client_node, expect_node=expect_node),
        return_exceptions=True)
    for r in results:
        if not isinstance(r, HandshakeError):
            assert not isinstance(r, BaseException), r
    return results


def test_matching_token_authenticates_both_ways():
    hello, server_node = run(dialog(expect_node=1))
    assert hello.node_id == 2 and hello.role == "peer" and server_node == 1


def test_admin_role_carries_no_node_id():
    hello, _ = run(dialog(role="admin", client_node=None))
    assert hello.role == "admin" and hello.node_id is None


@pytest.mark.parametrize("side", ["server", "client"])
def test_wrong_token_fails_on_both_sides(side):
    kw = {f"{side}_token": "not-the-token"}
    s_err, c_err = run(dialog(**kw))
    assert isinstance(s_err, HandshakeError) and isinstance(c_err, HandshakeError)
    assert WRONG_TOKEN in s_err.reason and WRONG_TOKEN in c_err.reason


@pytest.mark.parametrize("kw, words", [
    ({"client_cluster": "other"}, "wrong cluster id 'other'"),
    ({"role": "admin", "client_node": None, "admin_allowed": False}, "admin connections"),
    ({"client_node": 1}, "own id"),
    ({"expect_node": 9}, "expected node 9"),
])
def test_refusals_name_their_reason_on_both_sides(kw, words):
    s_err, c_err = run(dialog(**kw))
    assert words in s_err.reason and words in c_err.reason


def test_wrong_version_is_named():
    async def go():
        c, s = MemoryChannel.pair()
        server = asyncio.create_task(server_handshake(
            s, cluster_id=CLUSTER, token=TOKEN, node_id=1, admin_allowed=True))
        c.write_frame(Hello(CLUSTER, "peer", 2, b"n" * NONCE_SIZE, version=99).encode())
        with pytest.raises(HandshakeError, match="version 99 not supported"):
            await server
        assert decode(await c.read_frame()).reason.startswith("protocol version 99")
    run(go())


def test_empty_token_is_refused_locally():
    c, _ = MemoryChannel.pair()
    with pytest.raises(ValueError):
        run(client_handshake(c, cluster_id=CLUSTER, token="", role="peer", node_id=2))


# ----------------------------------------------------------- fuzzing

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2**63, max_value=2**64 - 1)
    | st.floats() | st.text(max_size=20) | st.binary(max_size=40),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=6),
    max_leaves=12)

field_maps = st.fixed_dictionaries(
    {}, optional={"type": st.sampled_from(["hello", "challenge", "auth", "ok", "reject", "x"]) | msgpack_values,
                  "version": st.just(1) | msgpack_values, "cluster": st.just(CLUSTER) | msgpack_values,
                  "role": st.sampled_from(["peer", "admin"]) | msgpack_values,
                  "node": st.integers(min_value=-1, max_value=2**64 - 1) | msgpack_values,
                  "nonce": st.binary(min_size=NONCE_SIZE, max_size=NONCE_SIZE) | msgpack_values,
                  "mac": st.binary(min_size=32, max_size=32) | msgpack_values,
                  "reason": msgpack_values})


@settings(max_examples=400)
@given(st.binary(max_size=200))
def test_decode_random_bytes_raises_only_handshake_error(data):
    try:
        decode(data)
    except HandshakeError:
        pass


@settings(max_examples=400)
@given(field_maps | msgpack_values)
def test_decode_random_msgpack_raises_only_handshake_error(obj):
    try:
        decode(msgpack.packb(obj, use_bin_type=True))
    except HandshakeError:
        pass


class FakeWriter:
    def __init__(self):
        self.out = bytearray()
        self.transport = self

    def write(self, data):
        self.out += data

    async def drain(self):
        pass

    def get_extra_info(self, name):
        return ("127.0.0.1", 9) if name == "peername" else None

    def close(self):
        pass

    def abort(self):
        pass

    def is_closing(self):
        return False


async def serve_bytes(chunks):
    """The server's handshake reading `chunks` from a stream, one read each."""
    reader = asyncio.StreamReader()
    conn = Connection(reader, FakeWriter())

    async def feed():
        for c in chunks:
            reader.feed_data(c)
            await asyncio.sleep(0)
        reader.feed_eof()

    feeder = asyncio.create_task(feed())
    try:
        return await server_handshake(conn, cluster_id=CLUSTER, token=TOKEN, node_id=1,
                                      admin_allowed=True)
    finally:
        await feeder


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=80), max_size=6)
       | st.lists(field_maps.map(lambda m: encode_frame(msgpack.packb(m, use_bin_type=True))), max_size=3))
def test_server_handshake_on_random_streams_raises_only_handshake_error(chunks):
    with pytest.raises(HandshakeError):
        run(serve_bytes(chunks))


def test_absurd_handshake_frame_length_is_a_handshake_error():
    with pytest.raises(HandshakeError, match="exceeds the maximum"):
        run(serve_bytes([b"\x7f\xff\xff\xff"]))


def test_hello_split_at_every_byte_boundary_still_gets_a_challenge():
    frame = encode_frame(Hello(CLUSTER, "peer", 2, b"n" * NONCE_SIZE).encode())

    async def go(i):
        reader = asyncio.StreamReader()
        writer = FakeWriter()
        conn = Connection(reader, writer)
        reader.feed_data(frame[:i])
        task = asyncio.create_task(server_handshake(conn, cluster_id=CLUSTER, token=TOKEN,
                                                    node_id=1, admin_allowed=True))
        await asyncio.sleep(0)
        reader.feed_data(frame[i:])
        reader.feed_eof()  # no auth follows
        with pytest.raises(HandshakeError, match="closed while waiting for auth"):
            await task
        challenge = FrameDecoder().feed(bytes(writer.out))[0]
        assert decode(challenge).node_id == 1

    for i in range(len(frame) + 1):
        run(go(i))
