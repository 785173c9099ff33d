"""DiskStorage: everything a Raft node must keep across a crash, in one
directory.

    <directory>/LOCK              flock(2)ed while open: one node per directory
    <directory>/hardstate.bin     term and vote (`hard_state`)
    <directory>/snapshot.bin      the latest snapshot (`snapshot`)
    <directory>/log/*.seg         the entries after it (`segment_log`)
    <directory>/log.synced        how much of the newest segment was synced (`synced`)

Figure 2 asks that currentTerm, votedFor and log[] be "updated on stable
storage before responding to RPCs".  The node does that by calling
`save_hard_state`, `append` and `truncate_from` as the core asks, then one
`sync()` before it sends anything: the appends of a whole batch share that
single fsync (group commit).  `save_hard_state` and `save_snapshot` are
durable on return by themselves, being whole-file replacements.

Snapshot and log are reconciled by the rule of §7 for InstallSnapshot, used
both when a snapshot is saved and on recovery: "If existing log entry has
same index and term as snapshot's last included entry, retain log entries
following it"; otherwise "discard the entire log".  Because the snapshot is
durable before any entry it covers is removed, a crash at any point leaves a
directory that recovers to the state before or after the save.

With fsync="never" every step runs except the fsyncs: a process crash
loses nothing, a power cut may lose the recent past.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from rafting.raft.lost_tail import record_lost_tail
from rafting.raft.messages import Entry, HardState, Snapshot, SnapshotMeta
from rafting.raft.node import Ready

from . import atomic, hard_state, snapshot as snapshot_file
from .atomic import fsync_dir
from .errors import CorruptLogError, StorageError
from .log_view import known_term
from .persist import persist_ready
from .segment_log import SegmentLog

log = logging.getLogger(__name__)

DEFAULT_SEGMENT_BYTES = 8 * 1024 * 1024
FSYNC_POLICIES = ("always", "never")
LOG_DIRNAME = "log"
LOCK_FILENAME = "LOCK"


class DiskStorage:
    """The durable state of one node.  Make one with `DiskStorage.open`.

    After open (and at any later moment): `hard_state`, `snapshot` (or
    None), and `entries`, the entries after the snapshot, contiguous from
    `first_index` to `last_index`.  `entries` is the store's own list, shared
    to save a copy: read it, never change it.
    """

    def __init__(
        self,
        directory: Path,
        fsync: str,
        lock_fd: int,
        hard_state_: HardState,
        snapshot_: Snapshot | None,
        log_: SegmentLog,
    ) -> None:
        self.directory = directory
        self.fsync = fsync
        self._durable = fsync == "always"
        self._lock_fd = lock_fd
        self._hard_state = hard_state_
        self._snapshot = snapshot_
        self._log = log_
        self._failed = False
        self._closed = False

    # --- opening and recovery -------------------------------------------

    @classmethod
    def open(
        cls,
        directory: str | os.PathLike[str],
        fsync: str = "always",
        segment_bytes: int = DEFAULT_SEGMENT_BYTES,
    ) -> DiskStorage:
        """Open (creating if needed) and recover the store in `directory`.
        Raises CorruptLogError / CorruptStateError for damaged files and
        StorageError for anything else that stops the node from starting."""
        if fsync not in FSYNC_POLICIES:
            raise ValueError(f"fsync must be one of {FSYNC_POLICIES}, not {fsync!r}")
        if segment_bytes < 1:
            raise ValueError(f"segment_bytes must be positive, not {segment_bytes}")
        directory = Path(directory)
        durable = fsync == "always"
        try:
            _make_dir(directory, durable)
            lock_fd = _lock(directory)
        except OSError as exc:
            raise StorageError(f"{directory}: cannot open: {exc}") from exc
        try:
            store = cls._recover(directory, fsync, lock_fd, segment_bytes)
        except BaseException:
            os.close(lock_fd)
            raise
        log.info(
            "%s: recovered term %d, vote %s, snapshot through %d, entries %d..%d",
            directory, store.hard_state.term, store.hard_state.voted_for,
            store.first_index - 1, store.first_index, store.last_index,
        )
        return store

    @classmethod
    def _recover(cls, directory: Path, fsync: str, lock_fd: int, segment_bytes: int) -> DiskStorage:
        durable = fsync == "always"
        hs_path = directory / hard_state.FILENAME
        snap_path = directory / snapshot_file.FILENAME
        try:
            atomic.remove_leftover_temp(hs_path)
            atomic.remove_leftover_temp(snap_path)
            payload = atomic.load(hs_path, hard_state.MAGIC)
            hs = HardState() if payload is None else hard_state.decode(hs_path, payload)
            payload = atomic.load(snap_path, snapshot_file.MAGIC)
            snap = None if payload is None else snapshot_file.decode(snap_path, payload)
            log_dir = directory / LOG_DIRNAME
            _make_dir(log_dir, durable)
            floor = snap.meta.last_included_index if snap else 0

            def before_losing_synced(index: int, term: int) -> None:
                # Durable before the log is cut: a crash in between must not
                # leave a shorter log and no memory of what it lost.
                nonlocal hs
                marked = record_lost_tail(hs, index, term)
                if marked != hs:
                    hs = marked
                    atomic.store(hs_path, hard_state.MAGIC, hard_state.encode(hs), durable=durable)
                    waits = (f"a leader's log through index {hs.lost_tail_index}" if hs.lost_tail_index
                             else "a leader of a later term")
                    log.warning("%s: lost synced log records in term %d; this node will not campaign, "
                                "and votes only for a log as up to date as the one it lost, until it "
                                "holds %s", directory, hs.term, waits)

            seglog = SegmentLog.open(log_dir, floor=floor, durable=durable, segment_bytes=segment_bytes,
                                     before_losing_synced=before_losing_synced)
            store = cls(directory, fsync, lock_fd, hs, snap, seglog)
            # With no snapshot the log must start at index 1.
            store._fit_log_to(snap.meta if snap else SnapshotMeta())
            # Make recovery's own removals and cuts durable.
            seglog.sync()
        except OSError as exc:
            raise StorageError(f"{directory}: cannot recover: {exc}") from exc
        return store

    def _fit_log_to(self, meta: SnapshotMeta) -> None:
        """§7: keep the entries after the snapshot if the log holds its last
        entry; otherwise the snapshot replaces the whole log."""
        index, term = meta.last_included_index, meta.last_included_term
        seglog = self._log
        if seglog.first_index > index + 1:
            raise CorruptLogError(
                seglog.first_path or seglog.directory, 0,
                f"log starts at index {seglog.first_index} but the snapshot ends at {index}",
            )
        if seglog.first_index == index + 1:
            return
        if seglog.term_at(index) == term:
            seglog.compact(index)
            return
        if seglog.entries:
            log.warning(
                "%s: discarding log entries %d..%d: they do not hold the snapshot's last entry "
                "(index %d, term %d)",
                seglog.directory, seglog.first_index, seglog.last_index, index, term,
            )
        seglog.reset(index)

    # --- reading ----------------------------------------------------------

    @property
    def hard_state(self) -> HardState:
        return self._hard_state

    @property
    def lost_synced(self) -> bool:
        """Recovery cut off log records that had been synced (see segment_log)."""
        return self._log.lost_synced

    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    @property
    def entries(self) -> list[Entry]:
        return self._log.entries

    @property
    def first_index(self) -> int:
        """Index of the first entry in `entries` (the snapshot's last + 1)."""
        return self._log.first_index

    @property
    def last_index(self) -> int:
        """Index of the last entry in the log, or the snapshot's last."""
        return self._log.last_index

    @property
    def last_term(self) -> int:
        return self.term_at(self.last_index) or 0

    def term_at(self, index: int) -> int | None:
        """Term of the entry at `index` if the log or the snapshot knows it
        (0 for index 0), else None."""
        known = known_term(self._snapshot, index)
        return known if known is not None else self._log.term_at(index)

    # --- writing ----------------------------------------------------------

    @contextlib.contextmanager
    def _writing(self, what: str) -> Iterator[None]:
        if self._closed:
            raise StorageError(f"{self.directory}: cannot {what}: the store is closed")
        if self._failed:
            raise StorageError(f"{self.directory}: cannot {what}: refused after an earlier write failure")
        try:
            yield
        except OSError as exc:
            # After a failed write or fsync the kernel may have dropped the
            # dirty pages and cleared the error: retrying could "succeed" over
            # lost data.  The only safe course is to stop writing.
            self._failed = True
            log.error("%s: %s failed (%s); refusing further writes", self.directory, what, exc)
            raise StorageError(f"{self.directory}: {what} failed: {exc}") from exc

    def save_hard_state(self, hs: HardState) -> None:
        """Replace term and vote atomically; durable on return with fsync="always"."""
        with self._writing("save the hard state"):
            if hs == self._hard_state:
                return
            path = self.directory / hard_state.FILENAME
            atomic.store(path, hard_state.MAGIC, hard_state.encode(hs), durable=self._durable)
            self._hard_state = hs

    def append(self, entries: Sequence[Entry]) -> None:
        """Write `entries`, which must start at `last_index + 1` and be
        contiguous (ValueError otherwise).  Durable after the next `sync()`."""
        with self._writing("append"):
            self._log.append(entries)

    def truncate_from(self, index: int) -> None:
        """Drop every entry with index >= `index` (ValueError if that reaches
        into the snapshot).  Durable by the time the next `sync()` returns."""
        with self._writing("truncate the log"):
            self._log.truncate_from(index)

    def save_snapshot(self, snapshot: Snapshot) -> None:
        """Replace the snapshot atomically (durable on return with
        fsync="always"), then drop the entries it covers, or the whole log if
        the log does not hold the snapshot's last entry with its term."""
        current = self._snapshot.meta.last_included_index if self._snapshot else 0
        if snapshot.meta.last_included_index < current:
            raise ValueError(
                f"snapshot through {snapshot.meta.last_included_index} is older than "
                f"the one stored (through {current})"
            )
        with self._writing("save a snapshot"):
            path = self.directory / snapshot_file.FILENAME
            atomic.store(path, snapshot_file.MAGIC, snapshot_file.encode(snapshot), durable=self._durable)
            self._snapshot = snapshot
            self._fit_log_to(snapshot.meta)

    def sync(self) -> None:
        """One fsync for everything appended or truncated since the last
        sync (with fsync="never": nothing beyond the writes already made)."""
        with self._writing("sync"):
            self._log.sync()

    def persist(self, ready: Ready) -> None:
        """Step 1 of the core's Ready contract (rafting/storage/persist.py):
        the writes in their order, then one fsync for the log."""
        persist_ready(self, ready)

    def close(self) -> None:
        """Sync what is pending (unless a write failed), release the files."""
        if self._closed:
            return
        try:
            if not self._failed:
                with self._writing("sync before close"):
                    self._log.sync()
        finally:
            self._closed = True
            self._log.close()
            os.close(self._lock_fd)

    def __enter__(self) -> DiskStorage:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"DiskStorage({str(self.directory)!r}, fsync={self.fsync!r}, "
            f"entries {self.first_index}..{self.last_index})"
        )


def _make_dir(directory: Path, durable: bool) -> None:
    if directory.is_dir():
        return
    directory.mkdir(parents=True, exist_ok=True)
    if durable:
        fsync_dir(directory.parent)


def _lock(directory: Path) -> int:
    """Two processes appending to one log would interleave records; the
    second to arrive (say a node restarted while its old process is only
    paused) is refused instead."""
    fd = os.open(directory / LOCK_FILENAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise StorageError(f"{directory}: in use by another process (it holds {LOCK_FILENAME})") from None
    except BaseException:
        os.close(fd)
        raise
    return fd
