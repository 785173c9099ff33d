"""The crash-state explorer: record a workload, rebuild every crash state
the model allows, recover each with the real DiskStorage, check the oracle.

    report = explore([WORKLOADS["compaction"]])
    print(report.summary())

For each workload: run it once for real under the `Recorder` (in a fresh
temporary directory), then for every crash point take the states of
`states.crash_states`, write each into a fresh directory (on /dev/shm when
there is one: recovery fsyncs, and tmpfs makes that free), open it with
`DiskStorage.open(dir, fsync="always")`, and check `oracle.check` against
the ledger the workload's driver held at that point.  Recovery results are
cached by image: most crash points share their states with a neighbour.
"""

from __future__ import annotations

import random
import shutil
import tempfile
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from rafting.raft.messages import HardState
from rafting.storage import DiskStorage, atomic, hard_state

from .oracle import Recovered, check
from .recorder import Op, Recorder
from .states import CrashState, Image, Model, crash_states
from .workloads import Driver, Workload

_SHM = Path("/dev/shm")


@dataclass(frozen=True)
class Violation:
    workload: str
    kind: str
    point: int
    after: str  # the last operation done before the crash
    family: str
    detail: str

    def __str__(self) -> str:
        return (f"[{self.workload}] {self.kind}: crash after op {self.point} ({self.after}); "
                f"{self.family}: {self.detail}")


@dataclass
class Report:
    model: Model
    workloads: list[str] = field(default_factory=list)
    operations: int = 0
    crash_points: int = 0
    states: int = 0  # (crash point, distinct image) pairs checked
    recoveries: int = 0  # distinct images recovered
    violations: list[Violation] = field(default_factory=list)
    seconds: float = 0.0

    def kinds(self) -> Counter[str]:
        return Counter(v.kind for v in self.violations)

    def summary(self, show: int = 3) -> str:
        """The figures, then for each kind of violation how many each
        workload had and the first one of (up to `show` of) those workloads."""
        lines = [f"{len(self.workloads)} workloads, {self.operations} recorded operations, "
                 f"{self.crash_points} crash points, {self.states} crash states checked "
                 f"({self.recoveries} distinct images recovered), {len(self.violations)} violations, "
                 f"{self.seconds:.1f} s (sector {self.model.sector} B, directory order {self.model.dir_order})"]
        for kind, n in sorted(self.kinds().items()):
            first: dict[str, Violation] = {}
            per: Counter[str] = Counter()
            for v in self.violations:
                if v.kind == kind:
                    per[v.workload] += 1
                    first.setdefault(v.workload, v)
            listed = ", ".join(f"{w} {c}" for w, c in list(per.items())[:8])
            more = f" and {len(per) - 8} more workloads" if len(per) > 8 else ""
            lines.append(f"  {n} x {kind}: {listed}{more}")
            lines += [f"    {v}" for v in list(first.values())[:show]]
        return "\n".join(lines)


def record(workload: Workload, root: Path) -> tuple[Recorder, Driver]:
    """Run `workload` in `root` (made if missing; empty), recording what its store does."""
    root.mkdir(parents=True, exist_ok=True)
    driver = Driver(root, workload.segment_bytes)
    if workload.prepare is not None:
        workload.prepare(driver)
    recorder = Recorder(root)
    driver.recorder = recorder
    with recorder:
        workload.run(driver)
    return recorder, driver


def explore(workloads: Iterable[Workload], model: Model = Model(), *, samples: int = 0,
            seed: int = 0) -> Report:
    started = time.monotonic()
    report = Report(model)
    scratch = Path(tempfile.mkdtemp(prefix="crash-states-", dir=_SHM if _SHM.is_dir() else None))
    try:
        for workload in workloads:
            _explore_one(workload, model, samples, random.Random(seed), scratch, report)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    report.seconds = time.monotonic() - started
    return report


def _explore_one(workload: Workload, model: Model, samples: int, rng: random.Random,
                 scratch: Path, report: Report) -> None:
    run_dir = Path(tempfile.mkdtemp(dir=scratch))
    recorder, driver = record(workload, run_dir)
    ops = recorder.ops
    report.workloads.append(workload.name)
    report.operations += len(ops)
    report.crash_points += len(ops) + 1
    cache: dict[Image, Recovered] = {}
    point, ledger = -1, driver.ledger_at(0)
    for state in crash_states(recorder.initial, ops, model, samples=samples, rng=rng):
        if state.point != point:
            point, ledger = state.point, driver.ledger_at(state.point)
        rec = cache.get(state.image)
        if rec is None:
            rec = cache[state.image] = recover(state.image, scratch, workload.segment_bytes)
        report.states += 1
        for kind, detail in check(ledger, rec):
            report.violations.append(Violation(workload.name, kind, state.point, _after(ops, state),
                                               state.family, detail))
    report.recoveries += len(cache)
    driver.release()
    shutil.rmtree(run_dir, ignore_errors=True)


def _after(ops: list[Op], state: CrashState) -> str:
    return str(ops[state.point - 1]) if state.point else "before the first"


def recover(image: Image, scratch: Path, segment_bytes: int) -> Recovered:
    """Write `image` into a fresh directory and recover the store in it."""
    target = Path(tempfile.mkdtemp(dir=scratch))
    try:
        dirs, files = image
        for rel in sorted(dirs):
            (target / rel).mkdir(parents=True, exist_ok=True)
        for rel, data in files:
            (target / rel).write_bytes(data)
        node = target / "node"
        left = _hard_state_left(node)
        try:
            store = DiskStorage.open(node, fsync="always", segment_bytes=segment_bytes)
        except Exception as exc:  # any refusal is a finding; the oracle reports it
            return Recovered(error=f"{type(exc).__name__}: {exc}".replace(str(target), "<state>"), left=left)
        try:
            snap = store.snapshot
            return Recovered(
                left=left, hard_state=store.hard_state,
                snapshot_index=snap.meta.last_included_index if snap else 0,
                terms=tuple((e.index, e.term) for e in store.entries))
        finally:
            store.close()
    finally:
        shutil.rmtree(target, ignore_errors=True)


def _hard_state_left(node: Path) -> HardState:
    """The hard state as the crash left it, before recovery rewrites it."""
    path = node / hard_state.FILENAME
    try:
        payload = atomic.load(path, hard_state.MAGIC)
    except Exception:
        return HardState()  # damaged: recovery will say so
    return HardState() if payload is None else hard_state.decode(path, payload)
