"""The hard state: Raft's currentTerm and votedFor (Figure 2, "persistent
state on all servers ... updated on stable storage before responding to
RPCs").  Losing either could let a server vote twice in one term, so the
file is replaced atomically (`atomic`) and checked by CRC on every load.

Payload: term u64, has_vote u8, voted_for i64 (0 when there is no vote),
lost_tail_term u64 (0: the log lost nothing it acknowledged), lost_tail_index
u64 and lost_tail_last_term u64 (how far the lost log reached),
little-endian.  A payload written before a field existed reads it as 0.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rafting.raft.messages import HardState

from .errors import CorruptStateError

FILENAME = "hardstate.bin"
MAGIC = b"RFTHS\x00\x00\x01"

_PAYLOAD = struct.Struct("<QBqQQQ")
# Every layout this file has had, newest last: payload size -> its fields.
_LAYOUTS = {layout.size: layout for layout in map(struct.Struct, ("<QBq", "<QBqQ", "<QBqQQQ"))}


def encode(hs: HardState) -> bytes:
    has_vote = hs.voted_for is not None
    return _PAYLOAD.pack(hs.term, has_vote, hs.voted_for if has_vote else 0, hs.lost_tail_term,
                         hs.lost_tail_index, hs.lost_tail_last_term)


def decode(path: Path, payload: memoryview) -> HardState:
    layout = _LAYOUTS.get(len(payload))
    if layout is None:
        raise CorruptStateError(path, f"hard state payload of {len(payload)} bytes")
    term, has_vote, voted_for, *lost = layout.unpack(payload)
    if has_vote not in (0, 1):
        raise CorruptStateError(path, f"bad vote flag {has_vote}")
    lost_term, lost_index, lost_last_term = (*lost, 0, 0, 0)[:3]
    return HardState(term, voted_for if has_vote else None, lost_term, lost_index, lost_last_term)
