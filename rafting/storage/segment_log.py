"""The Raft log on disk: append-only segment files of framed entry records.

The log lives in a directory of segment files, each named by the index of
its first entry and holding one framed record per entry, in index order
(the format, and what recovery makes of damage: rafting/storage/segment_file.py).

Appends go to the last segment; once it reaches `segment_bytes` the next
entry starts a new one, so that compaction after a snapshot (§7) is the
removal of whole files and never a rewrite.  Writes are plain pwrite(2)s into
the page cache and `sync()` makes all of them durable with one fsync (group
commit), so a batch of entries costs one disk flush however many it holds.
That flush of a segment is fdatasync(2) (`datasync`): the data and the
metadata needed to read it back (the size, the block map), without the
timestamps, which recovery never reads; on ext4 with five nodes syncing at
once it took 10-30% less time than fsync.  Directories are fsynced.

Recovery reads every segment and trusts nothing it has not checked; in the
last segment the synced length (`synced`, kept after every sync) tells an
unsynced torn batch (cut off) from lost synced records (cut off, and
`lost_synced` set so the node abstains until caught up) from a hole in
durable data (refused with `CorruptLogError`).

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
from collections.abc import Sequence
from pathlib import Path

from rafting.raft.messages import Entry

from .atomic import fsync_dir, write_all
from .errors import CorruptLogError
from .segment_file import SEGMENT_NAME, Segment, encode_entry, scan_segment, segment_name
from .synced import NOTHING, Mark, SyncedMarker

log = logging.getLogger(__name__)


def datasync(fd: int) -> None:
    """Make a segment's data durable, with its size and block map
    (fdatasync; fsync where there is none, as on macOS)."""
    getattr(os, "fdatasync", os.fsync)(fd)


class SegmentLog:
    """The entries after `floor` (the snapshot's last index), on disk and in memory."""

    def __init__(self, directory: Path, *, durable: bool, segment_bytes: int) -> None:
        self.directory = directory
        self._durable = durable
        self._segment_bytes = segment_bytes
        self._segments: list[Segment] = []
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
        must be cut off, `before_losing_synced(index, term)` runs first with
        the last entry synced (0, 0 if unknown): the store records that this
        node may have lost what it acknowledged, and how far that reached."""
        self = cls(directory, durable=durable, segment_bytes=segment_bytes)
        self._marker = marker = SyncedMarker(directory, durable=durable)
        marked = marker.loaded

        def lose() -> None:
            if not self.lost_synced:
                self.lost_synced = True
                if before_losing_synced is not None:
                    before_losing_synced(*(marked[2:] if marked else (0, 0)))
        found: list[tuple[int, Path]] = []
        for path in directory.iterdir():
            match = SEGMENT_NAME.match(path.name)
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
            entries, offsets, sound, lost = scan_segment(path, data, first, is_last, synced)
            if lost:
                lose()
            if not offsets:
                if not is_last:
                    raise CorruptLogError(path, 0, "empty segment in the middle of the log")
                if synced is not None and synced > 0:
                    lose()  # it held synced records
                # A crash between creating the segment and its first record.
                log.warning("%s: removing an empty final segment", path)
                path.unlink()
                self._dir_dirty = True
                continue
            if sound < len(data):
                self._cut_file(path, sound)
            self._segments.append(Segment(first, path, offsets, sound))
            self._entries.extend(entries)
        vanished = marked is not None and marked[1] > 0 and (not found or marked[0] > found[-1][0])
        # A segment whose synced entries the snapshot holds was compacted, not lost.
        compacted = marked is not None and 0 < marked[2] <= floor
        if vanished and not compacted and not self.lost_synced:
            log.warning("%s: the segment synced last (from index %d) is missing; this node may have "
                        "acknowledged entries it no longer holds", directory, marked[0])
            lose()
        self._floor = self._segments[0].first_index - 1 if self._segments else floor
        if self.lost_synced:
            # The marker still claims what was lost.  What stays is durable
            # (every cut above was synced), so say so, durably, before a new
            # record is written where the lost ones were: a stale claim over
            # unsynced new bytes would make a power cut look like a loss again.
            self._mark_synced(durable=True)
        return self

    def _cut_file(self, path: Path, size: int) -> None:
        fd = os.open(path, os.O_WRONLY)
        try:
            os.ftruncate(fd, size)
            if self._durable:
                # Before anything new is written where the torn bytes were.
                datasync(fd)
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

    def _writable_segment(self, next_index: int) -> Segment:
        last = self._segments[-1] if self._segments else None
        if last is None or last.size >= self._segment_bytes:
            return self._roll(next_index)
        if self._fd is None:
            self._fd = os.open(last.path, os.O_WRONLY)
        return last

    def _roll(self, first_index: int) -> Segment:
        if self._fd is not None:
            if self._durable and self._dirty:
                # Never let a later segment reach the disk ahead of an earlier
                # one: a power cut would leave a hole that recovery must call
                # corruption.
                datasync(self._fd)
            self._close_fd()
        path = self.directory / segment_name(first_index)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._dir_dirty = True
        segment = Segment(first_index, path)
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
        # The marker first, durably: a crash part-way must find it claiming
        # less than the disk holds, never bytes the cut removed.
        self._marker_write(self._mark_after_cut(index), durable=True)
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
                datasync(self._fd)
                self._dirty = False
            else:
                self._dirty = True
            del segment.offsets[keep:]
            segment.size = cut
        del self._entries[index - self._floor - 1 :]

    def _mark_after_cut(self, index: int) -> Mark:
        """What the marker may claim once the log ends before `index`: no
        more of the segment that will then be last than it claims now (or
        all of it, if that segment was rolled over -- synced whole -- and the
        marker names a later one), and S no further than the cut."""
        kept = [s for s in self._segments if s.first_index < index]
        if not kept:
            return NOTHING
        segment = kept[-1]
        cut = segment.offsets[index - segment.first_index] if segment.last_index >= index else segment.size
        current = self._marker.current if self._marker else NOTHING
        first, claimed, last, _ = current
        if first < segment.first_index:
            return current  # it names an older segment, which the cut keeps
        claimed = min(claimed, cut) if first == segment.first_index else cut
        last = min(last, index - 1)
        return (segment.first_index, claimed, last, self.term_at(last) or 0)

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
                # The marker names this segment: say it is gone before it
                # goes (after a power cut recovery still finds it compacted,
                # its S within the snapshot).
                self._marker_write(NOTHING)
            segment.path.unlink()
            self._dir_dirty = True

    def reset(self, floor: int) -> None:
        """Discard the whole log; the next entry will be `floor + 1`."""
        # The marker first, durably, as for a truncation.  Then newest
        # first, so that a crash part-way leaves a prefix, which the next
        # recovery discards again.  Durable before any new segment is
        # created, since a stale one left behind could sit among new ones.
        self._marker_write(NOTHING, durable=True)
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

    def sync(self) -> None:
        if self._durable:
            if self._dirty and self._fd is not None:
                datasync(self._fd)
            if self._dir_dirty:
                fsync_dir(self.directory)
        self._dirty = False
        self._dir_dirty = False
        self._mark_synced()

    def _mark_synced(self, durable: bool = False) -> None:
        """Record the last segment's synced length and the last entry
        synced (`synced`): only after the fsync it reports."""
        last = self._segments[-1] if self._segments else None
        value = NOTHING if last is None else (last.first_index, last.size, self.last_index,
                                              self.term_at(self.last_index) or 0)
        self._marker_write(value, durable=durable)

    def _marker_write(self, value: Mark, durable: bool = False) -> None:
        if self._marker is not None:
            self._marker.write(value, durable=durable)

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            self._dirty = False
            os.close(fd)

    def close(self) -> None:
        self._close_fd()
        if self._marker is not None:
            self._marker.close()
