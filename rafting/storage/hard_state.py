"""The hard state: Raft's currentTerm and votedFor (Figure 2, "persistent
state on all servers ... updated on stable storage before responding to
RPCs").  Losing either could let a server vote twice in one term, so the
file is replaced atomically (`atomic`) and checked by CRC on every load.

Payload: term u64, has_vote u8, voted_for i64 (0 when there is no vote),
lost_tail_term u64 (0: the log lost nothing it acknowledged), little-endian.
A payload without the last field (written before it existed) reads as 0.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rafting.raft.messages import HardState

from .errors import CorruptStateError

FILENAME = "hardstate.bin"
MAGIC = b"RFTHS\x00\x00\x01"

_OLD_PAYLOAD = struct.Struct("<QBq")
_PAYLOAD = struct.Struct("<QBqQ")


def encode(hs: HardState) -> bytes:
    has_vote = hs.voted_for is not None
    return _PAYLOAD.pack(hs.term, has_vote, hs.voted_for if has_vote else 0, hs.lost_tail_term)


def decode(path: Path, payload: memoryview) -> HardState:
    if len(payload) == _OLD_PAYLOAD.size:
        (term, has_vote, voted_for), lost_tail_term = _OLD_PAYLOAD.unpack(payload), 0
    elif len(payload) == _PAYLOAD.size:
        term, has_vote, voted_for, lost_tail_term = _PAYLOAD.unpack(payload)
    else:
        raise CorruptStateError(path, f"hard state payload of {len(payload)} bytes")
    if has_vote not in (0, 1):
        raise CorruptStateError(path, f"bad vote flag {has_vote}")
    return HardState(term=term, voted_for=voted_for if has_vote else None, lost_tail_term=lost_tail_term)
