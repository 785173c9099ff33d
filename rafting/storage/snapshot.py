"""The snapshot file: the state machine as of one log index, and the
cluster configuration as of that index (§7: "the last included index ...
the last included term ... the latest configuration as of last included
index").  Written whole and atomically (`atomic`) before any log entry it
covers is dropped, so at every moment the snapshot plus the log on disk
reach every durable entry.

Payload, little-endian: last_included_index u64, last_included_term u64,
voter count u32, learner count u32, voters i64..., learners i64..., then the
state machine's data to the end.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rafting.raft.messages import ClusterConfig, Snapshot, SnapshotMeta

from .errors import CorruptStateError

FILENAME = "snapshot.bin"
MAGIC = b"RFTSN\x00\x00\x01"

_FIXED = struct.Struct("<QQII")


def encode(snapshot: Snapshot) -> bytes:
    meta = snapshot.meta
    voters = sorted(meta.config.voters)
    learners = sorted(meta.config.learners)
    ids = voters + learners
    return b"".join(
        (
            _FIXED.pack(meta.last_included_index, meta.last_included_term, len(voters), len(learners)),
            struct.pack(f"<{len(ids)}q", *ids),
            bytes(snapshot.data),
        )
    )


def decode(path: Path, payload: memoryview) -> Snapshot:
    if len(payload) < _FIXED.size:
        raise CorruptStateError(path, f"snapshot payload of only {len(payload)} bytes")
    index, term, n_voters, n_learners = _FIXED.unpack_from(payload, 0)
    ids_end = _FIXED.size + 8 * (n_voters + n_learners)
    if ids_end > len(payload):
        raise CorruptStateError(path, f"{n_voters} voters and {n_learners} learners do not fit")
    ids = struct.unpack_from(f"<{n_voters + n_learners}q", payload, _FIXED.size)
    config = ClusterConfig(voters=frozenset(ids[:n_voters]), learners=frozenset(ids[n_voters:]))
    meta = SnapshotMeta(last_included_index=index, last_included_term=term, config=config)
    return Snapshot(meta=meta, data=bytes(payload[ids_end:]))
