"""The byte form of commands and snapshots: msgpack, with float arrays as raw float64.

The only module of the formation that knows msgpack. Arrays travel as
little-endian IEEE-754 float64 bytes, so a value survives the trip exactly
(no decimal text, no float32) and every node integrates the same bits.
Anything that does not unpack cleanly becomes a WireError, never another
exception, so callers facing bytes from a log or a peer need catch only that.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

_F8 = np.dtype("<f8")

# Commands are a handful of fields; a bound on nesting and sizes keeps a
# hostile entry from costing memory or recursion on every node.
_LIMITS = dict(max_str_len=1 << 16, max_bin_len=1 << 26, max_array_len=1 << 20, max_map_len=1 << 10)


class WireError(ValueError):
    """Bytes that are not a well-formed formation command or snapshot."""


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: Any) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"expected bytes, got {type(data).__name__}")
    try:
        return msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, **_LIMITS)
    except Exception as exc:  # msgpack raises a zoo of types for bad input
        raise WireError(f"not msgpack: {type(exc).__name__}: {exc}") from None


def array_to_bytes(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=_F8).tobytes()


def bytes_to_array(b: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """Read-only float64 array of exactly `shape`; finite values only (a NaN would poison every node)."""
    if not isinstance(b, bytes):
        raise WireError(f"{what}: expected float64 bytes, got {type(b).__name__}")
    count = 1
    for d in shape:
        count *= d
    if len(b) != 8 * count:
        raise WireError(f"{what}: expected {count} float64 values for shape {shape}, got {len(b)} bytes")
    a = np.frombuffer(b, dtype=_F8).reshape(shape).astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise WireError(f"{what}: non-finite value")
    a.setflags(write=False)
    return a
