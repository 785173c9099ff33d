"""The one byte form the core owns: a configuration as a CONFIG entry's data.

A CONFIG entry's data is `[voters, learners]` (sorted id lists), followed by
`[[id, "host:port"], ...]` when the configuration carries addresses, written
as msgpack -- the bytes every data directory and every AppendEntries has held
since the first release.  The core writes and reads that small subset of
msgpack itself (integers, arrays, UTF-8 strings) instead of importing msgpack
or being handed a codec:

- The bytes are part of the replicated log.  Every node of a cluster must
  read them alike, so the format belongs to the core that appends and
  interprets them, not to a codec injected per node that two nodes could
  disagree on.
- Entries already on disk or in flight stay byte-compatible: the writer
  emits exactly what `msgpack.packb` does for these values, and the reader
  takes every msgpack form of them (tests/raft/test_config_bytes.py checks
  both against msgpack itself and against an entry's literal old bytes).
- A CONFIG entry is a few dozen bytes written once per membership change,
  so a hundred lines of Python cost nothing measurable; the Raft messages,
  which are hot, keep the C msgpack in the wire codec outside the core
  (rafting/raft_wire.py), which encodes an InstallSnapshot's configuration
  with the same lists (`encode_config`, `decode_config`).

Decoding checks every field's type and refuses anything else with
`CodecError`: the bytes come from a leader over the network.
"""

from __future__ import annotations

import struct

from rafting.raft.messages import ClusterConfig

MAX_ID = 2**63 - 1
MAX_ADDRESS_LEN = 300
_MAX_DEPTH = 3  # [voters, learners, [[id, address], ...]]: three arrays deep


class CodecError(ValueError):
    """The bytes are not a well-formed Raft message or configuration."""


# --- the lists -------------------------------------------------------------

Lists = list[object]


def encode_config(config: ClusterConfig) -> Lists:
    out: Lists = [sorted(config.voters), sorted(config.learners)]
    if config.addresses:  # only then: a configuration without them keeps its old bytes
        out.append([[node, addr] for node, addr in config.addresses])
    return out


def expect_int(value: object, what: str) -> int:
    if type(value) is not int or not 0 <= value <= MAX_ID:
        raise CodecError(f"{what}: expected a non-negative integer, got {value!r:.40}")
    return value


def expect_list(value: object, what: str, length: int | None = None) -> Lists:
    if type(value) is not list or (length is not None and len(value) != length):
        raise CodecError(f"{what}: expected a list of {length} items" if length else f"{what}: expected a list")
    return value


def decode_config(value: object) -> ClusterConfig:
    if type(value) is not list or len(value) not in (2, 3):
        raise CodecError("config: expected a list of 2 or 3 items")
    voters = frozenset(expect_int(v, "voter id") for v in expect_list(value[0], "voters"))
    learners = frozenset(expect_int(v, "learner id") for v in expect_list(value[1], "learners"))
    addresses = {}
    for pair in expect_list(value[2], "addresses") if len(value) == 3 else ():
        node, addr = expect_list(pair, "address", 2)
        if type(addr) is not str or not 0 < len(addr) <= MAX_ADDRESS_LEN:
            raise CodecError(f"address: expected a host:port string, got {addr!r:.40}")
        addresses[expect_int(node, "address id")] = addr
    return ClusterConfig(voters, learners, tuple(sorted(addresses.items())))


# --- the bytes: msgpack's forms of integers, arrays and strings --------------


def _write(value: object, out: bytearray) -> None:
    # The smallest form msgpack.packb picks for each value.
    if type(value) is int:
        if 0 <= value < 0x80:
            out.append(value)
        elif -32 <= value < 0:
            out.append(value & 0xFF)
        elif value > 0:
            for limit, tag, fmt in ((1 << 8, 0xCC, ">B"), (1 << 16, 0xCD, ">H"), (1 << 32, 0xCE, ">I"),
                                    (1 << 64, 0xCF, ">Q")):
                if value < limit:
                    out += bytes((tag,)) + struct.pack(fmt, value)
                    return
            raise CodecError(f"integer {value} too large")
        else:
            for low, tag, fmt in ((-(1 << 7), 0xD0, ">b"), (-(1 << 15), 0xD1, ">h"), (-(1 << 31), 0xD2, ">i"),
                                  (-(1 << 63), 0xD3, ">q")):
                if value >= low:
                    out += bytes((tag,)) + struct.pack(fmt, value)
                    return
            raise CodecError(f"integer {value} too small")
    elif type(value) is str:
        data = value.encode("utf-8")
        n = len(data)
        if n < 32:
            out.append(0xA0 | n)
        elif n < 1 << 8:
            out += bytes((0xD9, n))
        elif n < 1 << 16:
            out += b"\xda" + struct.pack(">H", n)
        else:
            out += b"\xdb" + struct.pack(">I", n)
        out += data
    elif type(value) is list:
        n = len(value)
        if n < 16:
            out.append(0x90 | n)
        elif n < 1 << 16:
            out += b"\xdc" + struct.pack(">H", n)
        else:
            out += b"\xdd" + struct.pack(">I", n)
        for item in value:
            _write(item, out)
    else:
        raise CodecError(f"cannot encode {type(value).__name__}")


# tag -> (struct format, size) of the fixed-size integers
_INTS = {0xCC: (">B", 1), 0xCD: (">H", 2), 0xCE: (">I", 4), 0xCF: (">Q", 8),
         0xD0: (">b", 1), 0xD1: (">h", 2), 0xD2: (">i", 4), 0xD3: (">q", 8)}
_LENGTHS = {0xD9: (">B", 1), 0xDA: (">H", 2), 0xDB: (">I", 4), 0xDC: (">H", 2), 0xDD: (">I", 4)}


class _Reader:
    def __init__(self, data: bytes, max_depth: int = _MAX_DEPTH) -> None:
        self.data = data
        self.pos = 0
        self.max_depth = max_depth

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise CodecError("not a configuration: truncated")
        chunk = self.data[self.pos : self.pos + n]
        self.pos += n
        return chunk

    def number(self, fmt: str, size: int) -> int:
        value: int = struct.unpack(fmt, self.take(size))[0]
        return value

    def value(self, depth: int) -> object:
        tag = self.take(1)[0]
        if tag < 0x80:
            return tag
        if tag >= 0xE0:
            return tag - 0x100
        if tag in _INTS:
            return self.number(*_INTS[tag])
        if 0xA0 <= tag <= 0xBF or tag in (0xD9, 0xDA, 0xDB):
            n = tag & 0x1F if tag <= 0xBF else self.number(*_LENGTHS[tag])
            try:
                return self.take(n).decode("utf-8")
            except UnicodeDecodeError:
                raise CodecError("not a configuration: a string is not UTF-8") from None
        if 0x90 <= tag <= 0x9F or tag in (0xDC, 0xDD):
            n = tag & 0x0F if tag <= 0x9F else self.number(*_LENGTHS[tag])
            if depth >= self.max_depth:
                raise CodecError("not a configuration: nested too deep")
            if n > len(self.data) - self.pos:  # every item takes at least a byte
                raise CodecError("not a configuration: truncated")
            return [self.value(depth + 1) for _ in range(n)]
        raise CodecError(f"not a configuration: unexpected msgpack type 0x{tag:02x}")


def encode_config_bytes(config: ClusterConfig) -> bytes:
    """A configuration as the data of a CONFIG log entry."""
    out = bytearray()
    _write(encode_config(config), out)
    return bytes(out)


def decode_config_bytes(data: bytes) -> ClusterConfig:
    reader = _Reader(bytes(data))
    value = reader.value(0)
    if reader.pos != len(reader.data):
        raise CodecError(f"not a configuration: {len(reader.data) - reader.pos} bytes after it")
    return decode_config(value)
