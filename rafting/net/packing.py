"""msgpack maps for the layer's own control frames (handshake, admin RPC).

The one module of the network layer that imports msgpack.  Raft payloads are
opaque bytes to this package; only the frames the network layer itself
speaks are msgpack, and always a map with string keys at the top (plus the
handshake's MAC transcript, a list that is hashed, never sent).  The bytes
come from peers that may be hostile or broken, so unpacking is bounded (the
frame is already bounded by the decoder, and msgpack's
per-object limits are derived from it), rejects extension types, and turns
*every* failure of the unpacker into the one error class the caller names.
"""

from __future__ import annotations

import logging
from typing import Any

import msgpack

log = logging.getLogger(__name__)

# Control maps are small; these caps stop a dense frame of tiny containers
# from exploding into millions of Python objects.
MAX_CONTAINER_LEN = 4096


def _no_ext(code: int, data: bytes) -> Any:
    raise ValueError(f"msgpack extension type {code} not allowed")


def pack_map(obj: dict[str, Any]) -> bytes:
    return pack_value(obj)


def pack_value(obj: object) -> bytes:
    """msgpack bytes of `obj` (maps, lists, str, bytes, ints, None)."""
    data: bytes = msgpack.packb(obj, use_bin_type=True)
    return data


def unpack_map(data: bytes, error: type[Exception], what: str) -> dict[str, Any]:
    """Decode one msgpack map with string keys from untrusted `data`;
    any failure raises `error` with a message naming `what`."""
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            use_list=True,
            strict_map_key=True,
            ext_hook=_no_ext,
            timestamp=0,
            max_array_len=MAX_CONTAINER_LEN,
            max_map_len=MAX_CONTAINER_LEN,
            max_ext_len=0,
        )
    except Exception as e:  # untrusted input: msgpack may raise many kinds
        raise error(f"malformed {what}: {type(e).__name__}: {e}") from None
    if not isinstance(obj, dict):
        raise error(f"malformed {what}: expected a map, got {type(obj).__name__}")
    for key in obj:
        if not isinstance(key, str):
            raise error(f"malformed {what}: non-string key {key!r:.40}")
    return obj
