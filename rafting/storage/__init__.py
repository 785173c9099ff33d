"""Durable storage of one Raft node: log segments, hard state, snapshots.

See `disk` for the layout and the contract; `DiskStorage` is the one class a
node uses.
"""

from .disk import DEFAULT_SEGMENT_BYTES, DiskStorage
from .errors import CorruptLogError, CorruptStateError, StorageError

__all__ = ["DEFAULT_SEGMENT_BYTES", "CorruptLogError", "CorruptStateError", "DiskStorage", "StorageError"]
