"""How much of the log is known to have been synced.

After a power cut the pages of a batch that was written but never synced can
reach the disk in any order: a hole, then data.  Nobody was told about those
entries, so recovery may cut them off.  Bytes that a completed `sync()`
covered are another matter: this node may have acknowledged them, so damage
there is decay, not an interrupted write.  Recovery tells the two apart by
the synced length of the newest segment, kept next to the log directory
(`<store>/log.synced` for `<store>/log`):

    framed payload (`framing`) =
        first_index u64 | synced_bytes u64 | last_index u64 | last_term u64

the segment, how many of its bytes were synced, and the index and term of
the last entry synced (S: how far an acknowledgement of this node can have
reached; a node that lost synced records abstains until it holds a leader's
log through S, rafting/raft/lost_tail.py).  A payload of the first two
fields alone (written before the others existed) reads S as unknown.

The one rule: **the marker never claims more than the disk holds.**
  - It is rewritten in place (one small pwrite, no fsync of its own) after
    every `sync()`, only once the fsync it reports has returned.
  - Before the log shrinks (a truncation, a reset) the smaller value is
    written and fsynced, and only then is anything unlinked or cut: a crash
    in between leaves a marker that claims less than the disk holds, never
    more.
  - Compaction removes segments that the durable snapshot covers; when it
    removes the last one the marker is rewritten first, and recovery takes a
    missing segment whose synced entries all lie within the snapshot
    (S <= the snapshot's last index) for what it is: compacted, not lost.
  - With fsync="never" nothing is ever synced, so the marker claims nothing
    and recovery never abstains: such a node promises nothing.
The file is created durably with the log directory.

What it can and cannot say, honestly: a process crash (SIGKILL) loses no
page-cache write, so the marker is exact.  After a power cut it may be older
than the last sync (its own page had not been written back): damage in
bytes synced after that older value would be taken for an unsynced tail,
and S may be short of the last acknowledgement.  That needs decay of
freshly synced bytes *and* a power cut together; the other way round
(calling an unsynced tail synced) cannot happen.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from .atomic import fsync_dir, write_all
from .framing import HEADER_SIZE, Outcome, frame, read_frame

SUFFIX = ".synced"
_PAYLOAD = struct.Struct("<QQQQ")
_OLD_PAYLOAD = struct.Struct("<QQ")
NOTHING = (0, 0, 0, 0)  # no segment, nothing synced
_ENTRY_INDEX = struct.Struct("<Q")  # every entry record's payload starts with its index
_LOOKAHEAD = 64  # how many later indexes to look for past a damaged record

Mark = tuple[int, int, int, int]  # first_index, synced_bytes, last_index, last_term


class SyncedMarker:
    """The marker file of one log directory, open for rewriting."""

    def __init__(self, directory: Path, *, durable: bool) -> None:
        self.path = directory.parent / f"{directory.name}{SUFFIX}"
        self._durable = durable
        existed = self.path.exists()
        self.loaded: Mark | None = self._read() if existed else None
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        # What the file says now (as far as this process wrote it).
        self.current: Mark = self.loaded or NOTHING
        if not existed:
            self.write(NOTHING, durable=True)
            if durable:
                fsync_dir(directory.parent)

    def _read(self) -> Mark | None:
        """(first_index, synced_bytes, last_index, last_term), or None if the
        file is unreadable; last_index and last_term are 0 in a marker
        written before they were kept."""
        data = self.path.read_bytes()
        outcome, payload, _ = read_frame(data, 0)
        if outcome is not Outcome.OK:
            return None
        if len(payload) == _OLD_PAYLOAD.size:
            return (*_OLD_PAYLOAD.unpack(payload), 0, 0)
        if len(payload) == _PAYLOAD.size:
            return _PAYLOAD.unpack(payload)
        return None

    def write(self, value: Mark, *, durable: bool = False) -> None:
        if not self._durable:
            value = NOTHING  # fsync="never": nothing is ever synced
        if value == self.current and not durable:
            return
        write_all(self._fd, frame(_PAYLOAD.pack(*value)), 0)
        if durable and self._durable:
            os.fsync(self._fd)
        self.current = value

    def synced_bytes(self, first_index: int) -> int | None:
        """How many bytes of the segment starting at `first_index` (the last
        one) were synced: None if the marker is unreadable, 0 if it names an
        older segment (this one began after the last sync), -1 if it names a
        newer one (a synced segment has vanished)."""
        if self.loaded is None:
            return None
        marked_first, size, _, _ = self.loaded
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
