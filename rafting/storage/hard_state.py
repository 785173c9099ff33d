"""The hard state: Raft's currentTerm and votedFor (Figure 2, "persistent
state on all servers ... updated on stable storage before responding to
RPCs").  Losing either could let a server vote twice in one term, so the
file is replaced atomically (`atomic`) and checked by CRC on every load.

Payload: term u64, has_vote u8, voted_for i64 (0 when there is no vote),
little-endian.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rafting.raft.messages import HardState

from .errors import CorruptStateError

FILENAME = "hardstate.bin"
MAGIC = b"RFTHS\x00\x00\x01"

_PAYLOAD = struct.Struct("<QBq")


def encode(hs: HardState) -> bytes:
    has_vote = hs.voted_for is not None
    return _PAYLOAD.pack(hs.term, has_vote, hs.voted_for if has_vote else 0)


def decode(path: Path, payload: memoryview) -> HardState:
    if len(payload) != _PAYLOAD.size:
        raise CorruptStateError(path, f"hard state payload of {len(payload)} bytes")
    term, has_vote, voted_for = _PAYLOAD.unpack(payload)
    if has_vote not in (0, 1):
        raise CorruptStateError(path, f"bad vote flag {has_vote}")
    return HardState(term=term, voted_for=voted_for if has_vote else None)
