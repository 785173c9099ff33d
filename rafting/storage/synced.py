"""How much of the newest segment is known to have been synced.

After a power cut the pages of a batch that was written but never synced can
reach the disk in any order: a hole, then data.  Nobody was told about those
entries, so recovery may cut them off.  Bytes that a completed `sync()`
covered are another matter: this node may have acknowledged them, so damage
there is decay, not an interrupted write.  Recovery tells the two apart by
the synced length of the newest segment, kept next to the log directory
(`<store>/log.synced` for `<store>/log`):

    framed payload (`framing`) = first_index u64 | synced_bytes u64

rewritten in place (one small pwrite, no fsync of its own) after every
`sync()`, and fsynced when the segment shrinks or disappears (a truncation,
a reset), so that a stale value never claims bytes written later.  The file
is created durably with the log directory.

What it can and cannot say, honestly: a process crash (SIGKILL) loses no
page-cache write, so the marker is exact.  After a power cut it may be older
than the last sync (its own page had not been written back): damage in
bytes synced after that older value would be taken for an unsynced tail.
That needs decay of freshly synced bytes *and* a power cut together; the
other way round (calling an unsynced tail synced) cannot happen, since the
marker is written only after the fsync it reports returned.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from .atomic import fsync_dir, write_all
from .framing import HEADER_SIZE, Outcome, frame, read_frame

SUFFIX = ".synced"
_PAYLOAD = struct.Struct("<QQ")
_ENTRY_INDEX = struct.Struct("<Q")  # every entry record's payload starts with its index
_LOOKAHEAD = 64  # how many later indexes to look for past a damaged record


class SyncedMarker:
    """The marker file of one log directory, open for rewriting."""

    def __init__(self, directory: Path, *, durable: bool) -> None:
        self.path = directory.parent / f"{directory.name}{SUFFIX}"
        self._durable = durable
        existed = self.path.exists()
        self.loaded: tuple[int, int] | None = self._read() if existed else None
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        self._current: tuple[int, int] | None = None
        if not existed:
            self.write(0, 0, durable=True)
            if durable:
                fsync_dir(directory.parent)

    def _read(self) -> tuple[int, int] | None:
        """(first_index, synced_bytes), or None if the file is unreadable."""
        data = self.path.read_bytes()
        outcome, payload, _ = read_frame(data, 0)
        if outcome is not Outcome.OK or len(payload) != _PAYLOAD.size:
            return None
        return _PAYLOAD.unpack(payload)

    def write(self, first_index: int, synced_bytes: int, *, durable: bool = False) -> None:
        value = (first_index, synced_bytes)
        if value == self._current and not durable:
            return
        write_all(self._fd, frame(_PAYLOAD.pack(*value)), 0)
        if durable and self._durable:
            os.fsync(self._fd)
        self._current = value

    def synced_bytes(self, first_index: int) -> int | None:
        """How many bytes of the segment starting at `first_index` (the last
        one) were synced: None if the marker is unreadable, 0 if it names an
        older segment (this one began after the last sync), -1 if it names a
        newer one (a synced segment has vanished)."""
        if self.loaded is None:
            return None
        marked_first, size = self.loaded
        if marked_first == first_index:
            return size
        return 0 if marked_first < first_index else -1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def sound_record_after(data: bytes | memoryview, offset: int, limit: int, index: int) -> int | None:
    """The offset of a sound record holding one of the next few indexes after
    `index`, starting after `offset` and before `limit`, or None.  Damage
    followed by such a record is a hole in the middle of the log, not a lost
    tail.  Searching for the index bytes keeps this fast however long the
    segment."""
    view = memoryview(data)
    raw = bytes(view[:limit])
    for later in range(index + 1, index + 1 + _LOOKAHEAD):
        needle = _ENTRY_INDEX.pack(later)
        at = raw.find(needle, offset + 1)
        while at != -1:
            start = at - HEADER_SIZE
            if start > offset:
                outcome, _, _ = read_frame(view, start)
                if outcome is Outcome.OK:
                    return start
            at = raw.find(needle, at + 1)
    return None
