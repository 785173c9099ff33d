"""A CSV file another process appends to, read as it grows.

Each `read()` returns the rows of the whole lines added since the last one
(a line without its newline is still being written, or was torn by a crash:
it waits).  A file that shrank or was replaced (the merge at a run's end
rewrites events.csv) is read again from its start.  A missing file has no
rows yet.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path


class CsvTail:
    def __init__(self, path: Path, last_bytes: int | None = None) -> None:
        """With `last_bytes`, the first read starts that far from the end (at
        a line's start, the header read apart): a long file's old rows are
        not parsed to get to its new ones."""
        self.path = Path(path)
        self._offset = 0
        self._inode: int | None = None
        self._header: list[str] | None = None
        self._last_bytes = last_bytes

    def read(self) -> list[dict[str, str]]:
        try:
            st = os.stat(self.path)
        except OSError:
            return []
        if st.st_ino != self._inode or st.st_size < self._offset:
            self._offset, self._inode, self._header = 0, st.st_ino, None
            if self._last_bytes is not None and st.st_size > self._last_bytes:
                self._skip(st.st_size - self._last_bytes)
        if st.st_size == self._offset:
            return []
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read(st.st_size - self._offset)
        except OSError:  # gone since the stat (a merge replacing it): read it next time
            return []
        end = chunk.rfind(b"\n")
        if end < 0:
            return []
        self._offset += end + 1
        lines = chunk[:end].decode("utf-8", "replace").split("\n")
        rows = []
        for values in csv.reader(lines):
            if self._header is None:
                self._header = values
            elif len(values) == len(self._header):
                rows.append(dict(zip(self._header, values)))
        return rows

    def _skip(self, to: int) -> None:
        """Take the header from the file's first line, then go on from the
        first line that starts at or after `to`."""
        with open(self.path, "rb") as f:
            first = f.readline()
            if not first.endswith(b"\n"):
                return
            f.seek(to)
            f.readline()  # the rest of a line cut in two
            self._offset = max(f.tell(), len(first))
        self._header = next(csv.reader([first.decode("utf-8", "replace").rstrip("\n")]))
