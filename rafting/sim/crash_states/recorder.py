"""Record every file-system operation a store issues, as ALICE does
(Pillai et al., "All File Systems Are Not Created Equal", OSDI 2014).

`Recorder` is a context manager that wraps the `os` functions the storage
calls (open, pwrite, write, fsync, fdatasync, ftruncate, replace, rename,
unlink, remove, mkdir, close) for the time it is entered.  Each call still
happens -- the workload runs for real in a temporary directory -- and, if it
touches a path under the recorder's root, is appended to `ops` as an `Op`.
Operations name inodes, not paths: an fd is resolved to the inode it was
opened on, so a write through an fd whose name was since renamed or
unlinked lands where the kernel would put it.  pathlib's `unlink` and
`mkdir` call `os.unlink` and `os.mkdir`, so they are seen too; reads
(`Path.read_bytes` goes through `io.open`) change nothing and are not.

The recorder keeps its own picture of the tree (names -> inodes, inode ->
contents) by applying each op, and `verify()` compares that picture with
the real directory: a call the storage makes that is not wrapped here (a
new `os.rmdir`, say) would make every crash state built from the ops wrong,
so the explorer calls it after each workload step and refuses to go on.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Operation kinds.  Name operations change a directory entry; data
# operations change an inode's bytes; barriers change nothing but what a
# crash may lose.
CREATE, MKDIR, UNLINK, RENAME = "create", "mkdir", "unlink", "rename"
WRITE, TRUNCATE = "write", "truncate"
FSYNC, FDATASYNC, FSYNC_DIR, CLOSE = "fsync", "fdatasync", "fsync_dir", "close"
NAME_OPS = frozenset({CREATE, MKDIR, UNLINK, RENAME})
DATA_OPS = frozenset({WRITE, TRUNCATE})
ROOT_INODE = 0


@dataclass(frozen=True, slots=True)
class Op:
    kind: str
    inode: int  # the file or directory written, synced, named or unnamed
    path: str  # relative to the root, as it was named when issued (for reading the trace)
    dir: int = -1  # name ops: the directory whose entry changes (rename: the source's)
    name: str = ""  # name ops: the entry (rename: the source)
    new_dir: int = -1  # rename: the destination's directory
    new_name: str = ""  # rename: the destination
    offset: int = 0  # write: where it starts; truncate: the new size
    data: bytes = b""  # write: the bytes written

    def __str__(self) -> str:
        if self.kind == WRITE:
            return f"{self.kind} {self.path} [{self.offset}, {self.offset + len(self.data)})"
        if self.kind == TRUNCATE:
            return f"{self.kind} {self.path} to {self.offset}"
        if self.kind == RENAME:
            return f"{self.kind} {self.path} -> {self.new_name}"
        return f"{self.kind} {self.path}"


@dataclass
class Tree:
    """A directory tree by inode: what the recorder believes is on disk (all
    ops kept), and what `states` rebuilds for a crash."""

    entries: dict[int, dict[str, int]] = field(default_factory=lambda: {ROOT_INODE: {}})
    contents: dict[int, bytes] = field(default_factory=dict)

    def copy(self) -> Tree:
        return Tree({d: dict(names) for d, names in self.entries.items()}, dict(self.contents))

    def apply(self, op: Op, data: bytes | None = None) -> None:
        """Apply one name or data op (a torn write passes the bytes that
        reached the disk as `data`, already laid over the old ones)."""
        if op.kind in (CREATE, MKDIR):
            self.entries.setdefault(op.dir, {})[op.name] = op.inode
            if op.kind == MKDIR:
                self.entries.setdefault(op.inode, {})
            else:
                self.contents.setdefault(op.inode, b"")
        elif op.kind == UNLINK:
            self.entries.get(op.dir, {}).pop(op.name, None)
        elif op.kind == RENAME:
            self.entries.get(op.dir, {}).pop(op.name, None)
            self.entries.setdefault(op.new_dir, {})[op.new_name] = op.inode
        elif op.kind == WRITE:
            self.contents[op.inode] = data if data is not None else overlay(
                self.contents.get(op.inode, b""), op.offset, op.data)
        elif op.kind == TRUNCATE:
            old = self.contents.get(op.inode, b"")
            self.contents[op.inode] = old[: op.offset].ljust(op.offset, b"\0")

    def image(self) -> tuple[frozenset[str], tuple[tuple[str, bytes], ...]]:
        """What a reader of the tree sees from the root: its directories and
        its files with their bytes (an inode no name reaches is invisible)."""
        dirs: set[str] = set()
        files: list[tuple[str, bytes]] = []
        todo = [(ROOT_INODE, "")]
        while todo:
            inode, prefix = todo.pop()
            for name, child in self.entries.get(inode, {}).items():
                rel = f"{prefix}{name}"
                if child in self.entries:
                    dirs.add(rel)
                    todo.append((child, rel + "/"))
                else:
                    files.append((rel, self.contents.get(child, b"")))
        return frozenset(dirs), tuple(sorted(files))


def overlay(old: bytes, offset: int, data: bytes) -> bytes:
    """`old` with `data` written at `offset` (a hole before it reads as zeros)."""
    return old[:offset].ljust(offset, b"\0") + data + old[offset + len(data):]


class Recorder:
    """Records what happens under `root` while entered; `initial` is the
    tree found there on entry (taken as durable)."""

    WRAPPED = ("open", "pwrite", "write", "fsync", "fdatasync", "ftruncate", "replace",
               "rename", "unlink", "remove", "mkdir", "close")

    def __init__(self, root: Path) -> None:
        self.root = os.path.abspath(root)
        self.ops: list[Op] = []
        self.initial = Tree()
        self._tree = Tree()
        self._inodes: dict[str, int] = {"": ROOT_INODE}  # relative path -> inode
        self._fds: dict[int, int] = {}
        self._next_inode = ROOT_INODE + 1
        self._saved: dict[str, Callable[..., Any]] = {}
        self._scan()

    # --- the tree on entry --------------------------------------------------

    def _scan(self) -> None:
        for here, dirs, files in os.walk(self.root):
            rel_here = os.path.relpath(here, self.root)
            rel_here = "" if rel_here == "." else rel_here
            parent = self._inodes[rel_here]
            for name in sorted(dirs):
                inode = self._new_inode(_join(rel_here, name))
                self.initial.entries[parent][name] = inode
                self.initial.entries[inode] = {}
            for name in sorted(files):
                inode = self._new_inode(_join(rel_here, name))
                self.initial.entries[parent][name] = inode
                self.initial.contents[inode] = Path(here, name).read_bytes()
        self._tree = self.initial.copy()

    def _new_inode(self, rel: str) -> int:
        inode, self._next_inode = self._next_inode, self._next_inode + 1
        self._inodes[rel] = inode
        return inode

    # --- entering and leaving -----------------------------------------------

    def __enter__(self) -> Recorder:
        for name in self.WRAPPED:
            self._saved[name] = getattr(os, name)
            setattr(os, name, getattr(self, f"_{name}"))
        return self

    def __exit__(self, *exc_info: object) -> None:
        for name, real in self._saved.items():
            setattr(os, name, real)
        self._saved.clear()

    @property
    def count(self) -> int:
        return len(self.ops)

    def verify(self) -> None:
        """Raise if the recorded ops do not explain the real directory."""
        real = Recorder(Path(self.root)).initial.image()
        believed = self._tree.image()
        if real != believed:
            raise AssertionError(
                f"{self.root}: the recorded operations do not explain the directory (an os call "
                f"the recorder does not wrap?): on disk {_describe(real)}, recorded {_describe(believed)}")

    # --- bookkeeping ----------------------------------------------------------

    def _rel(self, path: Any, dir_fd: int | None = None) -> str | None:
        """The path relative to the root, or None if it lies outside."""
        if dir_fd is not None or isinstance(path, int):
            return None
        full = os.path.abspath(os.fsdecode(os.fspath(path)))
        rel = os.path.relpath(full, self.root)
        if rel == ".":
            return ""
        return None if rel.startswith("..") else rel

    def _parent(self, rel: str) -> tuple[int, str]:
        head, name = os.path.split(rel)
        return self._inodes[head], name

    def _record(self, op: Op) -> None:
        self.ops.append(op)
        self._tree.apply(op)

    def _path_of(self, inode: int) -> str:
        for rel, known in self._inodes.items():
            if known == inode:
                return rel
        return f"<inode {inode}>"

    # --- the wrapped calls ----------------------------------------------------

    def _open(self, path: Any, flags: int, mode: int = 0o777, *, dir_fd: int | None = None) -> int:
        rel = self._rel(path, dir_fd)
        existed = rel is not None and rel in self._inodes
        fd: int = self._saved["open"](path, flags, mode, dir_fd=dir_fd)
        if rel is None:
            return fd
        if not existed:
            if not flags & os.O_CREAT:
                raise AssertionError(f"{rel}: opened but never seen created (made outside the recorder?)")
            parent, name = self._parent(rel)
            inode = self._new_inode(rel)
            self._record(Op(CREATE, inode, rel, dir=parent, name=name))
        else:
            inode = self._inodes[rel]
            if flags & os.O_TRUNC and inode not in self._tree.entries:
                self._record(Op(TRUNCATE, inode, rel, offset=0))
        self._fds[fd] = inode
        return fd

    def _pwrite(self, fd: int, data: Any, offset: int) -> int:
        return self._wrote(fd, data, offset, self._saved["pwrite"](fd, data, offset))

    def _write(self, fd: int, data: Any) -> int:
        offset = os.lseek(fd, 0, os.SEEK_CUR) if fd in self._fds else 0
        return self._wrote(fd, data, offset, self._saved["write"](fd, data))

    def _wrote(self, fd: int, data: Any, offset: int, written: int) -> int:
        """Record the `written` bytes of `data` a write put at `offset`."""
        if fd in self._fds:
            inode = self._fds[fd]
            chunk = bytes(memoryview(data)[:written])
            self._record(Op(WRITE, inode, self._path_of(inode), offset=offset, data=chunk))
        return written

    def _sync(self, which: str, fd: int) -> None:
        self._saved[which](fd)
        if fd in self._fds:
            inode = self._fds[fd]
            kind = FSYNC_DIR if inode in self._tree.entries else (FSYNC if which == "fsync" else FDATASYNC)
            self._record(Op(kind, inode, self._path_of(inode)))

    def _fsync(self, fd: int) -> None:
        self._sync("fsync", fd)

    def _fdatasync(self, fd: int) -> None:
        self._sync("fdatasync", fd)

    def _ftruncate(self, fd: int, length: int) -> None:
        self._saved["ftruncate"](fd, length)
        if fd in self._fds:
            inode = self._fds[fd]
            self._record(Op(TRUNCATE, inode, self._path_of(inode), offset=length))

    def _move(self, which: str, src: Any, dst: Any, **kw: Any) -> None:
        self._saved[which](src, dst, **kw)
        rel_src, rel_dst = self._rel(src), self._rel(dst)
        if rel_src is None and rel_dst is None:
            return
        if rel_src is None or rel_dst is None or kw:
            raise AssertionError(f"{which} {src} -> {dst}: across the recorder's root")
        src_dir, src_name = self._parent(rel_src)
        dst_dir, dst_name = self._parent(rel_dst)
        inode = self._inodes.pop(rel_src)
        self._inodes[rel_dst] = inode
        self._record(Op(RENAME, inode, rel_src, dir=src_dir, name=src_name, new_dir=dst_dir, new_name=dst_name))

    def _replace(self, src: Any, dst: Any, **kw: Any) -> None:
        self._move("replace", src, dst, **kw)

    def _rename(self, src: Any, dst: Any, **kw: Any) -> None:
        self._move("rename", src, dst, **kw)

    def _unlink_as(self, which: str, path: Any, dir_fd: int | None = None) -> None:
        self._saved[which](path, dir_fd=dir_fd)
        rel = self._rel(path, dir_fd)
        if rel is None:
            return
        parent, name = self._parent(rel)
        inode = self._inodes.pop(rel)
        self._record(Op(UNLINK, inode, rel, dir=parent, name=name))

    def _unlink(self, path: Any, *, dir_fd: int | None = None) -> None:
        self._unlink_as("unlink", path, dir_fd)

    def _remove(self, path: Any, *, dir_fd: int | None = None) -> None:
        self._unlink_as("remove", path, dir_fd)

    def _mkdir(self, path: Any, mode: int = 0o777, *, dir_fd: int | None = None) -> None:
        self._saved["mkdir"](path, mode, dir_fd=dir_fd)
        rel = self._rel(path, dir_fd)
        if rel is None:
            return
        parent, name = self._parent(rel)
        inode = self._new_inode(rel)
        self._record(Op(MKDIR, inode, rel, dir=parent, name=name))

    def _close(self, fd: int) -> None:
        self._saved["close"](fd)
        inode = self._fds.pop(fd, None)
        if inode is not None:
            self._record(Op(CLOSE, inode, self._path_of(inode)))


def _join(head: str, name: str) -> str:
    return os.path.join(head, name) if head else name


def _describe(image: tuple[frozenset[str], tuple[tuple[str, bytes], ...]]) -> str:
    dirs, files = image
    return f"dirs {sorted(dirs)}, files {[(p, len(b)) for p, b in files]}"
