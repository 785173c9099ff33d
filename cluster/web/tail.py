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
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._inode: int | None = None
        self._header: list[str] | None = None

    def read(self) -> list[dict[str, str]]:
        try:
            st = os.stat(self.path)
        except OSError:
            return []
        if st.st_ino != self._inode or st.st_size < self._offset:
            self._offset, self._inode, self._header = 0, st.st_ino, None
        if st.st_size == self._offset:
            return []
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            chunk = f.read(st.st_size - self._offset)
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
