"""The snapshot file: the state machine as of one log index, and the
cluster configuration as of that index (§7: "the last included index ...
the last included term ... the latest configuration as of last included
index").  Written whole and atomically (`atomic`) before any log entry it
covers is dropped, so at every moment the snapshot plus the log on disk
reach every durable entry.

Payload, little-endian: last_included_index u64, last_included_term u64,
voter count u32, learner count u32, voters i64..., learners i64..., then the
state machine's data to the end.  When the configuration carries addresses
(nodes that joined from other hosts), the top bit of the voter count is set
and the ids are followed by an address block -- its length u32, then UTF-8
lines "id host:port" -- before the data.  A configuration without addresses
is written exactly as before, so older snapshot files read unchanged.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rafting.raft.messages import ClusterConfig, Snapshot, SnapshotMeta

from .errors import CorruptStateError

FILENAME = "snapshot.bin"
MAGIC = b"RFTSN\x00\x00\x01"

_FIXED = struct.Struct("<QQII")
_LEN = struct.Struct("<I")
_HAS_ADDRESSES = 1 << 31


def encode(snapshot: Snapshot) -> bytes:
    meta = snapshot.meta
    voters = sorted(meta.config.voters)
    learners = sorted(meta.config.learners)
    ids = voters + learners
    flag, block = 0, b""
    if meta.config.addresses:
        text = "".join(f"{node} {addr}\n" for node, addr in meta.config.addresses).encode()
        flag, block = _HAS_ADDRESSES, _LEN.pack(len(text)) + text
    return b"".join(
        (
            _FIXED.pack(meta.last_included_index, meta.last_included_term, len(voters) | flag, len(learners)),
            struct.pack(f"<{len(ids)}q", *ids),
            block,
            bytes(snapshot.data),
        )
    )


def decode(path: Path, payload: memoryview) -> Snapshot:
    if len(payload) < _FIXED.size:
        raise CorruptStateError(path, f"snapshot payload of only {len(payload)} bytes")
    index, term, n_voters, n_learners = _FIXED.unpack_from(payload, 0)
    has_addresses, n_voters = bool(n_voters & _HAS_ADDRESSES), n_voters & ~_HAS_ADDRESSES
    ids_end = _FIXED.size + 8 * (n_voters + n_learners)
    if ids_end > len(payload):
        raise CorruptStateError(path, f"{n_voters} voters and {n_learners} learners do not fit")
    ids = struct.unpack_from(f"<{n_voters + n_learners}q", payload, _FIXED.size)
    addresses, data_start = (), ids_end
    if has_addresses:
        addresses, data_start = _decode_addresses(path, payload, ids_end)
    config = ClusterConfig(voters=frozenset(ids[:n_voters]), learners=frozenset(ids[n_voters:]), addresses=addresses)
    meta = SnapshotMeta(last_included_index=index, last_included_term=term, config=config)
    return Snapshot(meta=meta, data=bytes(payload[data_start:]))


def _decode_addresses(path: Path, payload: memoryview, start: int) -> tuple[tuple[tuple[int, str], ...], int]:
    if start + _LEN.size > len(payload):
        raise CorruptStateError(path, "the address block's length is missing")
    (size,) = _LEN.unpack_from(payload, start)
    end = start + _LEN.size + size
    if end > len(payload):
        raise CorruptStateError(path, f"an address block of {size} bytes does not fit")
    try:
        lines = bytes(payload[start + _LEN.size:end]).decode().splitlines()
        pairs = sorted((int(node), addr) for node, addr in (line.split(" ", 1) for line in lines))
    except ValueError as exc:
        raise CorruptStateError(path, f"unreadable address block: {exc}") from None
    return tuple(pairs), end
