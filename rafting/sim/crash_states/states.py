"""The on-disk states a crash may leave, under a stated model.

The model (what the kernel and the disk promise, and nothing more):
  - Durability.  A write or truncation of a file is durable once an fsync
    or fdatasync of that file has returned after it.  A name operation
    (create, mkdir, unlink, rename) is durable once an fsync of its
    directory has returned after it.  An fsync of a file does *not* make
    its name durable (POSIX does not promise it; ext4 happens to): a new
    file needs its directory fsynced.  What is durable is never damaged --
    the model has no decay, so a state here never needs abstention to be
    right unless a workload damaged its store before the recording began.
  - Loss.  Every operation not yet durable at the crash may be lost or
    kept, independently, except that name operations of one directory
    persist in the order they were issued (`dir_order="prefix"`: a
    journalled file system such as ext4 or XFS commits a directory's
    changes in order).  `dir_order="any"` keeps only the order of
    operations on the same name (POSIX, no journal).
  - Data pages of one file reach the disk in any order: keeping a later
    write and losing an earlier one leaves a hole (zeros past the old end).
  - Tearing.  A write is atomic per `sector` bytes of the file: it may be
    cut at a sector boundary (a prefix), reach the disk only in its last
    sector (a hole, then data), or -- when it extends the file -- leave the
    new size with none of its data (zeros).  The default sector is 64
    bytes, scaled down as the tests scale segments down (200 bytes), so a
    batch crosses sectors as an 8 MiB segment's batches cross 4 KiB ones;
    every small file the store rewrites (the synced marker, 28 bytes; the
    hard state, 45) still fits in one, as on a real disk.

A process crash (SIGKILL) is the state with every operation kept: the page
cache survives.  Enumerating every subset explodes, so each crash point
(after each recorded operation, and before the first) yields a bounded,
deduplicated family:
  (a) everything kept (the process crash), (b) only the durable state,
  (c) every prefix of the pending operations in issue order, the last one
      of each prefix also torn in each way,
  (d) each pending operation lost with the rest kept (with what depends on
      it: later name operations of its directory),
  (e) each pending operation kept alone (with what it depends on),
  (f) each pending write torn with the rest kept,
  (g) with `samples`, that many seeded random subsets, random writes torn.
What it does not cover: two or more losses at once outside (c) and (g),
a torn write combined with other losses outside (c) and (g), decay of
durable bytes, and a rename across directories (never made durable here;
the storage does not issue one).
"""

from __future__ import annotations

import random
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from .recorder import DATA_OPS, FDATASYNC, FSYNC, FSYNC_DIR, NAME_OPS, RENAME, WRITE, Op, Tree, overlay

Image = tuple[frozenset[str], tuple[tuple[str, bytes], ...]]
_MAX_CUTS = 7  # a long write is cut at no more than this many sector boundaries


@dataclass(frozen=True)
class Model:
    sector: int = 64
    dir_order: str = "prefix"  # or "any"

    def __post_init__(self) -> None:
        if self.sector < 1 or self.dir_order not in ("prefix", "any"):
            raise ValueError(f"bad crash model {self}")


@dataclass(frozen=True)
class CrashState:
    point: int  # the crash came after ops[:point]
    family: str  # how this state was chosen, for reading a violation
    image: Image


Tear = tuple[str, int]  # ("prefix", cut) | ("suffix", cut) | ("unwritten", 0)


def covers(barrier: Op, op: Op) -> bool:
    """Does a completed `barrier` make `op` (issued before it) durable?"""
    if barrier.kind in (FSYNC, FDATASYNC):
        return op.kind in DATA_OPS and op.inode == barrier.inode
    if barrier.kind == FSYNC_DIR:
        return op.kind in NAME_OPS and op.dir == barrier.inode and (op.kind != RENAME or op.new_dir == op.dir)
    return False


def tears(op: Op, sector: int) -> list[Tear]:
    """The ways a write may be torn (besides lost and whole)."""
    start, end = op.offset, op.offset + len(op.data)
    cuts = list(range((start // sector + 1) * sector, end, sector))
    if len(cuts) > _MAX_CUTS:
        cuts = [cuts[round(k * (len(cuts) - 1) / (_MAX_CUTS - 1))] for k in range(_MAX_CUTS)]
    found: list[Tear] = [("prefix", cut) for cut in cuts]
    if cuts:
        found.append(("suffix", cuts[-1]))
    found.append(("unwritten", 0))
    return found


def torn_bytes(old: bytes, op: Op, tear: Tear) -> bytes:
    how, cut = tear
    split = cut - op.offset
    if how == "prefix":
        return overlay(old, op.offset, op.data[:split])
    if how == "suffix":
        return overlay(old, cut, op.data[split:])
    end = op.offset + len(op.data)
    return old.ljust(end, b"\0")  # the new size, none of the data


class _Pending:
    """The operations not yet durable at one crash point, and the order the
    model keeps among them."""

    def __init__(self, ops: Sequence[Op], indexes: list[int], model: Model) -> None:
        self.ops, self.indexes, self.model = ops, indexes, model

    def _related(self, a: Op, b: Op) -> bool:
        if a.kind not in NAME_OPS or b.kind not in NAME_OPS:
            return False
        if self.model.dir_order == "prefix":
            return bool({a.dir, a.new_dir} & {b.dir, b.new_dir} - {-1})
        keys = {(a.dir, a.name), (a.new_dir, a.new_name)}
        return bool(keys & {(b.dir, b.name), (b.new_dir, b.new_name)} - {(-1, "")})

    def without(self, i: int) -> set[int]:
        """All pending but `i` and the later ones that may not persist without it."""
        gone = {i}
        for k in self.indexes:
            if k > i and any(self._related(self.ops[g], self.ops[k]) for g in gone):
                gone.add(k)
        return set(self.indexes) - gone

    def alone(self, i: int) -> set[int]:
        """`i` and the earlier ones it may not persist without."""
        kept = {i}
        for k in reversed(self.indexes):
            if k < i and any(self._related(self.ops[k], self.ops[g]) for g in kept):
                kept.add(k)
        return kept

    def sample(self, rng: random.Random) -> tuple[set[int], dict[int, Tear]]:
        """A random subset closed under the model's order, a few writes torn."""
        keep_p = rng.choice((0.2, 0.5, 0.8))
        kept: set[int] = set()
        dropped: list[int] = []
        for k in self.indexes:
            blocked = any(self._related(self.ops[d], self.ops[k]) for d in dropped)
            if not blocked and rng.random() < keep_p:
                kept.add(k)
            else:
                dropped.append(k)
        torn = {k: rng.choice(tears(self.ops[k], self.model.sector))
                for k in sorted(kept) if self.ops[k].kind == WRITE and rng.random() < 0.2}
        return kept, torn


def crash_states(initial: Tree, ops: Sequence[Op], model: Model = Model(), *,
                 samples: int = 0, rng: random.Random | None = None) -> Iterator[CrashState]:
    """Every state of the family above, for every crash point, each image
    once per crash point."""
    rng = rng or random.Random(0)
    durable = initial.copy()
    pending: list[int] = []
    for point in range(len(ops) + 1):
        if point:
            op = ops[point - 1]
            if op.kind in NAME_OPS or op.kind in DATA_OPS:
                pending.append(point - 1)
            else:
                covered = [i for i in pending if covers(op, ops[i])]
                # Durable ops of one object precede its pending ones, and ops
                # on different objects commute: applying them now is exact.
                for i in covered:
                    durable.apply(ops[i])
                pending = [i for i in pending if not covers(op, ops[i])]
        seen: set[Image] = set()
        for family, kept, torn in _family(_Pending(ops, pending, model), samples, rng):
            image = _build(durable, ops, pending, kept, torn)
            if image not in seen:
                seen.add(image)
                yield CrashState(point, family, image)


def _family(p: _Pending, samples: int, rng: random.Random) -> Iterator[tuple[str, set[int], dict[int, Tear]]]:
    ix, ops, sector = p.indexes, p.ops, p.model.sector
    n = len(ix)
    yield "all kept (process crash)", set(ix), {}
    yield "durable only (every pending op lost)", set(), {}
    for j in range(1, n):
        yield f"the first {j} of {n} pending ops", set(ix[:j]), {}
    for j in range(1, n + 1):
        last = ix[j - 1]
        if ops[last].kind == WRITE:
            for tear in tears(ops[last], sector):
                yield f"the first {j} of {n} pending ops, op {last} torn {tear}", set(ix[:j]), {last: tear}
    for i in ix:
        yield f"op {i} lost, the rest kept", p.without(i), {}
        yield f"op {i} kept alone", p.alone(i), {}
        if ops[i].kind == WRITE:
            for tear in tears(ops[i], sector):
                yield f"op {i} torn {tear}, the rest kept", set(ix), {i: tear}
    for s in range(samples):
        kept, torn = p.sample(rng)
        yield f"random subset {s}: kept {sorted(kept)}, torn {torn}", kept, torn


def _build(durable: Tree, ops: Sequence[Op], pending: list[int], kept: set[int], torn: dict[int, Tear]) -> Image:
    tree = durable.copy()
    for i in pending:
        if i not in kept:
            continue
        op = ops[i]
        if i in torn:
            tree.apply(op, torn_bytes(tree.contents.get(op.inode, b""), op, torn[i]))
        else:
            tree.apply(op)
    return tree.image()
