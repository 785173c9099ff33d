"""The Raft log on disk: append-only segment files of framed entry records.

The log lives in a directory of segments, each named by the index of its
first entry (`00000000000000000001.seg`) and holding one framed record
(`framing`) per entry, in index order, with no gaps:

    payload = index u64 | term u64 | kind u8 | data...     (little-endian)

Appends go to the last segment; once it reaches `segment_bytes` the next
entry starts a new one, so that compaction after a snapshot (§7) is the
removal of whole files and never a rewrite.  Writes are plain pwrite(2)s into
the page cache and `sync()` makes all of them durable with one fsync (group
commit), so a batch of entries costs one disk flush however many it holds.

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
    caught up (rafting/raft/node.py, `_abstaining`);
  - within it, followed by sound records: a hole in durable data; refused
    with `CorruptLogError`, as is damage in any earlier segment.
A store without a readable marker (written before it existed) falls back to
the old rule: damage at the very end is a torn write, anything else refused.

To keep that distinction sound across a power cut, the log never lets bytes
become durable out of order: a segment is fsynced before the next one is
started, and a truncation (unlinks, then ftruncate) is made durable before
any new record is written where the old ones were.  Both are rare (every
`segment_bytes`, and when a follower meets a new leader's conflicting
suffix, §5.3), so they cost nothing on the common path.

The entries above the snapshot are also kept in memory: the node reads its
log far more often than it recovers it, and a list of the very `Entry`
objects it appended costs one pointer each.
"""

from __future__ import annotations

import logging
import os
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rafting.raft.messages import Entry, EntryKind

from .atomic import fsync_dir, write_all
from .errors import CorruptLogError
from .framing import HEADER_SIZE, Outcome, frame, read_frame
from .synced import SyncedMarker, sound_record_after

log = logging.getLogger(__name__)

SEGMENT_SUFFIX = ".seg"
_SEGMENT_NAME = re.compile(r"^(\d{20})\.seg$")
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
class _Segment:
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


def _scan(path: Path, data: bytes, first_index: int, is_last: bool,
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
                "bytes -- this node may have acknowledged them and will not vote until caught up",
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
                    "entries from %d on and will not vote until caught up", path, offset, synced, index)
        return entries, offsets, offset, True
    return entries, offsets, offset, False


class SegmentLog:
    """The entries after `floor` (the snapshot's last index), on disk and in memory."""

    def __init__(self, directory: Path, *, durable: bool, segment_bytes: int) -> None:
        self.directory = directory
        self._durable = durable
        self._segment_bytes = segment_bytes
        self._segments: list[_Segment] = []
        self._entries: list[Entry] = []
        self._floor = 0
        self._fd: int | None = None  # the last segment, open for writing
        self._dirty = False  # the last segment has writes not yet fsynced
        self._dir_dirty = False  # names created or removed since the last fsync
        self._marker: SyncedMarker | None = None
        self.lost_synced = False  # recovery cut off records that had been synced

    # --- reading ----------------------------------------------------------

    @property
    def entries(self) -> list[Entry]:
        return self._entries

    @property
    def first_index(self) -> int:
        return self._floor + 1

    @property
    def last_index(self) -> int:
        return self._floor + len(self._entries)

    @property
    def first_path(self) -> Path | None:
        return self._segments[0].path if self._segments else None

    def term_at(self, index: int) -> int | None:
        if self._floor < index <= self.last_index:
            return self._entries[index - self._floor - 1].term
        return None

    # --- recovery ---------------------------------------------------------

    @classmethod
    def open(cls, directory: Path, *, floor: int, durable: bool, segment_bytes: int,
             before_losing_synced=None) -> SegmentLog:
        """Recover the log in `directory`.  Segments wholly below `floor`
        are removed unread: the snapshot replaces them.  If synced records
        must be cut off, `before_losing_synced()` runs first (the store
        records that this node may have lost what it acknowledged)."""
        self = cls(directory, durable=durable, segment_bytes=segment_bytes)
        self._marker = marker = SyncedMarker(directory, durable=durable)
        found: list[tuple[int, Path]] = []
        for path in directory.iterdir():
            match = _SEGMENT_NAME.match(path.name)
            if match:
                found.append((int(match[1]), path))
            else:
                log.warning("%s: ignoring a file that is not a log segment", path)
        found.sort()
        # A segment whose successor starts at or below floor + 1 holds only
        # entries the snapshot covers: a compaction was cut short.
        while len(found) >= 2 and found[1][0] <= floor + 1:
            _, path = found.pop(0)
            log.info("%s: removing a segment covered by the snapshot at index %d", path, floor)
            path.unlink()
            self._dir_dirty = True
        for position, (first, path) in enumerate(found):
            is_last = position == len(found) - 1
            if self._segments and first != self._segments[-1].last_index + 1:
                expected = self._segments[-1].last_index + 1
                raise CorruptLogError(path, 0, f"segment starts at index {first}, expected {expected}")
            data = path.read_bytes()
            synced = marker.synced_bytes(first) if is_last else None
            entries, offsets, sound, lost = _scan(path, data, first, is_last, synced)
            if lost:
                self.lost_synced = True
                if before_losing_synced is not None:
                    before_losing_synced()
            if not offsets:
                if not is_last:
                    raise CorruptLogError(path, 0, "empty segment in the middle of the log")
                if synced is not None and synced > 0 and not lost:
                    lost = self.lost_synced = True  # it held synced records
                    if before_losing_synced is not None:
                        before_losing_synced()
                # A crash between creating the segment and its first record.
                log.warning("%s: removing an empty final segment", path)
                path.unlink()
                self._dir_dirty = True
                continue
            if sound < len(data):
                self._cut_file(path, sound)
            self._segments.append(_Segment(first, path, offsets, sound))
            self._entries.extend(entries)
        marked = marker.loaded
        vanished = marked is not None and marked[1] > 0 and (not found or marked[0] > found[-1][0])
        if vanished and not self.lost_synced:
            # The marker names a synced segment after the last one found.
            log.warning("%s: the segment synced last (from index %d) is missing; this node may have "
                        "acknowledged entries it no longer holds", directory, marker.loaded[0])
            self.lost_synced = True
            if before_losing_synced is not None:
                before_losing_synced()
        self._floor = self._segments[0].first_index - 1 if self._segments else floor
        return self

    def _cut_file(self, path: Path, size: int) -> None:
        fd = os.open(path, os.O_WRONLY)
        try:
            os.ftruncate(fd, size)
            if self._durable:
                # Before anything new is written where the torn bytes were.
                os.fsync(fd)
        finally:
            os.close(fd)

    # --- writing ----------------------------------------------------------

    def append(self, entries: Sequence[Entry]) -> None:
        if not entries:
            return
        expected = self.last_index + 1
        for offset, entry in enumerate(entries):
            if entry.index != expected + offset:
                raise ValueError(
                    f"entry index {entry.index} does not follow the log (expected {expected + offset})"
                )
        records = [encode_entry(entry) for entry in entries]
        position = 0
        while position < len(records):
            segment = self._writable_segment(entries[position].index)
            start = size = segment.size
            count = len(segment.offsets)
            offsets: list[int] = []
            while position < len(records) and (count == 0 or size < self._segment_bytes):
                offsets.append(size)
                size += len(records[position])
                position += 1
                count += 1
            assert self._fd is not None
            write_all(self._fd, b"".join(records[position - len(offsets) : position]), start)
            self._dirty = True
            segment.offsets.extend(offsets)
            segment.size = size
        self._entries.extend(entries)

    def _writable_segment(self, next_index: int) -> _Segment:
        last = self._segments[-1] if self._segments else None
        if last is None or last.size >= self._segment_bytes:
            return self._roll(next_index)
        if self._fd is None:
            self._fd = os.open(last.path, os.O_WRONLY)
        return last

    def _roll(self, first_index: int) -> _Segment:
        if self._fd is not None:
            if self._durable and self._dirty:
                # Never let a later segment reach the disk ahead of an earlier
                # one: a power cut would leave a hole that recovery must call
                # corruption.
                os.fsync(self._fd)
            self._close_fd()
        path = self.directory / segment_name(first_index)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._dir_dirty = True
        segment = _Segment(first_index, path)
        self._segments.append(segment)
        return segment

    def truncate_from(self, index: int) -> None:
        """Drop every entry with index >= `index` (§5.3: "delete the existing
        entry and all that follow it")."""
        if index <= self._floor:
            raise ValueError(
                f"cannot truncate from {index}: entries through {self._floor} are in the snapshot"
            )
        if index > self.last_index:
            return
        # Newest first, so that a crash part-way leaves a prefix of the log.
        removed = False
        while self._segments and self._segments[-1].first_index >= index:
            segment = self._segments.pop()
            self._close_fd()
            segment.path.unlink()
            removed = True
        if removed:
            self._dir_dirty = True
            if self._durable:
                fsync_dir(self.directory)
                self._dir_dirty = False
        if self._segments and self._segments[-1].last_index >= index:
            segment = self._segments[-1]
            keep = index - segment.first_index
            cut = segment.offsets[keep]
            if self._fd is None:
                self._fd = os.open(segment.path, os.O_WRONLY)
            os.ftruncate(self._fd, cut)
            if self._durable:
                # Durable before new records overwrite the old ones in place.
                os.fsync(self._fd)
                self._dirty = False
            else:
                self._dirty = True
            del segment.offsets[keep:]
            segment.size = cut
        del self._entries[index - self._floor - 1 :]
        # Never let the marker claim bytes that later writes will put here.
        self._write_marker(durable=True)

    def compact(self, through: int) -> None:
        """Forget the entries up to `through`, which a durable snapshot now
        holds, and remove the segments that hold nothing else."""
        assert self._floor <= through <= self.last_index
        del self._entries[: through - self._floor]
        self._floor = through
        # Oldest first, so that a crash part-way leaves a suffix that still
        # reaches the snapshot.  A segment partly covered stays.
        while self._segments and self._segments[0].last_index <= through:
            segment = self._segments.pop(0)
            if not self._segments:
                self._close_fd()
            segment.path.unlink()
            self._dir_dirty = True

    def reset(self, floor: int) -> None:
        """Discard the whole log; the next entry will be `floor + 1`."""
        # Newest first, so that a crash part-way leaves a prefix, which the
        # next recovery discards again.  Durable before any new segment is
        # created, since a stale one left behind could sit among new ones.
        removed = bool(self._segments)
        while self._segments:
            segment = self._segments.pop()
            self._close_fd()
            segment.path.unlink()
        self._entries.clear()
        self._floor = floor
        if removed:
            self._dir_dirty = True
            if self._durable:
                fsync_dir(self.directory)
                self._dir_dirty = False
        self._write_marker(durable=True)

    def sync(self) -> None:
        if self._durable:
            if self._dirty and self._fd is not None:
                os.fsync(self._fd)
            if self._dir_dirty:
                fsync_dir(self.directory)
        self._dirty = False
        self._dir_dirty = False
        self._write_marker()

    def _write_marker(self, durable: bool = False) -> None:
        """Record the last segment's synced length (`synced`): only after
        the fsync it reports, and durably when the log shrank."""
        if self._marker is None:
            return
        last = self._segments[-1] if self._segments else None
        self._marker.write(last.first_index if last else 0, last.size if last else 0, durable=durable)

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            self._dirty = False
            os.close(fd)

    def close(self) -> None:
        self._close_fd()
        if self._marker is not None:
            self._marker.close()
