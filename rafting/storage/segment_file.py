"""One log segment file: its name, its records, and reading it back.

The log lives in a directory of segments, each named by the index of its
first entry (`00000000000000000001.seg`) and holding one framed record
(`framing`) per entry, in index order, with no gaps:

    payload = index u64 | term u64 | kind u8 | data...     (little-endian)

Recovery reads every segment and trusts nothing it has not checked: each
record's CRCs, that each record holds the index after the previous one, and
that each segment starts where the one before ended.  In the last segment,
the synced length (`synced`, kept after every sync) says what damage means:
  - beyond it: an unsynced batch, torn or with pages that reached the disk
    out of order (a hole, then data) -- nobody was told of those entries,
    so they are cut off with a warning;
  - within it, reaching to the end of the sound data: synced records lost
    (decay, a bad sector) -- cut off too, but the node may have acknowledged
    them, so `lost_synced` is set (and `before_losing_synced` called before
    anything is cut) and the node abstains from elections until it has
    caught up (rafting/raft/lost_tail.py);
  - within it, followed by sound records: a hole in durable data; refused
    with `CorruptLogError`, as is damage in any earlier segment.
A store without a readable marker (written before it existed) falls back to
the old rule: damage at the very end is a torn write, anything else refused.

The log itself (appending, rolling, truncating, compacting) is
rafting/storage/segment_log.py.
"""

from __future__ import annotations

import logging
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from rafting.raft.messages import Entry, EntryKind

from .errors import CorruptLogError
from .framing import HEADER_SIZE, Outcome, frame, read_frame
from .synced import sound_record_after

log = logging.getLogger(__name__)

SEGMENT_SUFFIX = ".seg"
SEGMENT_NAME = re.compile(r"^(\d{20})\.seg$")
_ENTRY = struct.Struct("<QQB")


def segment_name(first_index: int) -> str:
    return f"{first_index:020d}{SEGMENT_SUFFIX}"


def encode_entry(entry: Entry) -> bytes:
    try:
        head = _ENTRY.pack(entry.index, entry.term, int(entry.kind))
    except struct.error as exc:
        raise ValueError(f"entry {entry.index} (term {entry.term}) cannot be stored: {exc}") from None
    return frame(head + bytes(entry.data))


@dataclass
class Segment:
    first_index: int
    path: Path
    offsets: list[int] = field(default_factory=list)  # offsets[i]: record of first_index + i
    size: int = 0  # bytes of complete records

    @property
    def last_index(self) -> int:
        return self.first_index + len(self.offsets) - 1


def _is_torn(outcome: Outcome, data: bytes, offset: int, end: int) -> bool:
    """Could this damage be an unfinished final write rather than decay?"""
    if outcome in (Outcome.SHORT_HEADER, Outcome.SHORT_PAYLOAD):
        return True  # the file ends inside the record
    if outcome is Outcome.BAD_PAYLOAD:
        return end == len(data)  # the last record, and nothing after it
    # A header that fails its CRC cannot tell us where the record ends; it is
    # an unfinished write only if nothing but zeros (unwritten blocks) follows.
    rest = offset + HEADER_SIZE
    return data.count(0, rest) == len(data) - rest


def scan_segment(path: Path, data: bytes, first_index: int, is_last: bool,
          synced: int | None = None) -> tuple[list[Entry], list[int], int, bool]:
    """The entries of one segment, their offsets, where the sound records
    end, and whether the damage cut off there lay in synced bytes.  `synced`
    is the last segment's synced length (None: unknown)."""
    view = memoryview(data)
    entries: list[Entry] = []
    offsets: list[int] = []
    offset, index = 0, first_index
    while offset < len(data):
        outcome, payload, end = read_frame(view, offset)
        if outcome is Outcome.OK:
            assert payload is not None
            if len(payload) < _ENTRY.size:
                reason = f"record of {len(payload)} bytes is too short for an entry"
                raise CorruptLogError(path, offset, reason)
            got, term, kind = _ENTRY.unpack_from(payload)
            if got != index:
                raise CorruptLogError(path, offset, f"record holds index {got}, expected {index}")
            try:
                kind = EntryKind(kind)
            except ValueError:
                raise CorruptLogError(path, offset, f"unknown entry kind {kind}") from None
            entries.append(Entry(got, term, kind, bytes(payload[_ENTRY.size :])))
            offsets.append(offset)
            offset, index = end, index + 1
            continue
        if is_last and synced is not None:
            if synced >= 0 and offset >= synced:
                log.warning(
                    "%s: damaged record at byte offset %d (%s) lies past the %d synced bytes: an "
                    "unfinished batch nobody was told of; truncating %d bytes",
                    path, offset, outcome.value, synced, len(data) - offset,
                )
                return entries, offsets, offset, False
            limit = len(data) if synced < 0 else min(synced, len(data))
            later = sound_record_after(data, offset, limit, index)
            if later is not None:
                raise CorruptLogError(
                    path, offset, f"{outcome.value} in synced data, followed by a sound record at "
                    f"byte offset {later}: durable entries are damaged")
            log.warning(
                "%s: synced records damaged from byte offset %d (%s, entry %d on); truncating %d "
                "bytes -- this node may have acknowledged them and abstains until caught up",
                path, offset, outcome.value, index, len(data) - offset,
            )
            return entries, offsets, offset, True
        if is_last and _is_torn(outcome, data, offset, end):
            log.warning(
                "%s: torn final record at byte offset %d (%s); truncating %d bytes",
                path, offset, outcome.value, len(data) - offset,
            )
            break
        where = "followed by further data" if is_last else "in a segment that is not the last"
        raise CorruptLogError(path, offset, f"{outcome.value}, {where}")
    if is_last and synced is not None and offset < synced:
        # Whole records, but fewer bytes than were synced: cut at a boundary.
        log.warning("%s: ends at byte %d, before the %d bytes synced; this node may have acknowledged "
                    "entries from %d on and abstains until caught up", path, offset, synced, index)
        return entries, offsets, offset, True
    return entries, offsets, offset, False
