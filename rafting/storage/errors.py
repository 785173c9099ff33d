"""What can go wrong with a node's disk, as the node sees it.

Two kinds of failure, handled in opposite ways.  An I/O failure (a write or an
fsync that returns an error) means the kernel may already have dropped the
pages it could not write, so nothing said about the data afterwards can be
trusted: the store raises `StorageError` and refuses every later write, and
the node stops rather than carry on with a log it cannot vouch for.
Corruption found while recovering means bytes that were once durable are no
longer what was written; Raft's safety rests on durable state (Figure 2), so
the store never skips such bytes silently: it raises, naming the file and the
byte offset, and leaves the files as they are for a human to look at.
"""

from __future__ import annotations

from pathlib import Path


class StorageError(Exception):
    """The store cannot do what was asked, and the node should stop."""


class CorruptLogError(StorageError):
    """A log segment holds a damaged record that is not a torn final write."""

    def __init__(self, path: Path, offset: int, reason: str) -> None:
        super().__init__(f"{path}: corrupt log at byte offset {offset}: {reason}")
        self.path = path
        self.offset = offset
        self.reason = reason


class CorruptStateError(StorageError):
    """The hard-state or snapshot file does not hold what was written."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: corrupt file: {reason}")
        self.path = path
        self.reason = reason
