"""Length-prefixed framing: any split of a valid stream decodes to the same
frames; any byte string yields frames or FrameError, and never a large
allocation."""

import struct
import tracemalloc

import pytest
from hypothesis import given, settings, strategies as st

from rafting.net import FrameDecoder, FrameError, encode_frame
from rafting.net.framing import HEADER_SIZE

pytestmark = pytest.mark.timeout(60)

payloads = st.lists(st.binary(max_size=300), max_size=8)


def decode_all(chunks, max_frame_size=1 << 20):
    d = FrameDecoder(max_frame_size)
    out = []
    for c in chunks:
        out.extend(d.feed(c))
    return out, d


def test_frame_is_big_endian_length_then_payload():
    assert encode_frame(b"abc") == b"\x00\x00\x00\x03abc"
    assert encode_frame(b"") == b"\x00\x00\x00\x00"


def test_several_frames_in_one_chunk():
    stream = b"".join(encode_frame(p) for p in [b"a", b"", b"bc"])
    out, d = decode_all([stream])
    assert out == [b"a", b"", b"bc"] and d.buffered == 0


def test_valid_stream_split_at_every_byte_boundary():
    frames = [b"x" * 5, b"", b"hello world", bytes(range(256))]
    stream = b"".join(encode_frame(p) for p in frames)
    for i in range(len(stream) + 1):
        out, d = decode_all([stream[:i], stream[i:]])
        assert out == frames, i
        assert d.buffered == 0
    out, _ = decode_all([stream[i:i + 1] for i in range(len(stream))])
    assert out == frames


@given(payloads, st.lists(st.integers(min_value=0, max_value=4000), max_size=10))
def test_any_split_decodes_to_the_same_frames(frames, cuts):
    stream = b"".join(encode_frame(p) for p in frames)
    cuts = sorted({c % (len(stream) + 1) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]
    out, d = decode_all(chunks)
    assert out == frames and d.buffered == 0


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=64), max_size=10), st.integers(min_value=0, max_value=64))
def test_random_bytes_give_frames_or_frame_error_only(chunks, max_frame_size):
    d = FrameDecoder(max_frame_size)
    try:
        for c in chunks:
            for f in d.feed(c):
                assert len(f) <= max_frame_size
            # never holds more than one frame in progress
            assert d.buffered <= HEADER_SIZE + max_frame_size
    except FrameError:
        pass


def test_absurd_length_raises_without_allocating():
    tracemalloc.start()
    try:
        d = FrameDecoder()  # default 16 MiB limit
        with pytest.raises(FrameError, match="4294967295"):
            d.feed(b"\xff\xff\xff\xff" + b"x" * 10)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024


def test_length_is_checked_before_the_payload_arrives():
    d = FrameDecoder(100)
    assert d.feed(struct.pack(">I", 100)) == []
    with pytest.raises(FrameError):
        FrameDecoder(100).feed(struct.pack(">I", 101)[:4])


def test_decoder_stays_failed():
    d = FrameDecoder(10)
    with pytest.raises(FrameError):
        d.feed(struct.pack(">I", 11))
    with pytest.raises(FrameError):
        d.feed(encode_frame(b"ok"))


def test_maximum_frame_size_is_inclusive():
    d = FrameDecoder(8)
    assert d.feed(encode_frame(b"12345678", 8)) == [b"12345678"]
    with pytest.raises(FrameError):
        encode_frame(b"123456789", 8)


def test_buffered_reports_a_truncated_frame():
    d = FrameDecoder()
    d.feed(encode_frame(b"abcdef")[:6])
    assert d.buffered == 6


def test_bad_maximum_is_a_value_error():
    with pytest.raises(ValueError):
        FrameDecoder(-1)
    with pytest.raises(ValueError):
        FrameDecoder(2**32)


def test_frames_before_a_bad_length_are_delivered_then_the_error():
    d = FrameDecoder(10)
    assert d.feed(encode_frame(b"ok") + struct.pack(">I", 11)) == [b"ok"]
    assert d.failed is not None
    with pytest.raises(FrameError):
        d.feed(b"")
