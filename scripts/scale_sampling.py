"""What scripts/bench_scale.py samples of a running cluster without talking
to any node: the times new frames first appear in a positions.csv, and each
node process's CPU and memory from /proc."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

TICKS = os.sysconf("SC_CLK_TCK")


class FrameWatch:
    """The times new frames first appear in one positions.csv (appended whole
    lines at a time; its first column is the frame)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.partial = b""
        self.last_frame: int | None = None
        self.seen: list[tuple[float, int]] = []  # (monotonic time, frame), frames increasing

    def poll(self, now: float) -> None:
        try:
            size = os.stat(self.path).st_size
        except OSError:
            return
        if size <= self.offset:
            return
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            data = self.partial + f.read(size - self.offset)
        self.offset = size
        lines = data.split(b"\n")
        self.partial = lines.pop()
        newest = None
        for line in reversed(lines):
            head = line.split(b",", 1)[0]
            if head.isdigit():
                newest = int(head)
                break
        if newest is not None and (self.last_frame is None or newest > self.last_frame):
            self.last_frame = newest
            self.seen.append((now, newest))

    def intervals_ms(self) -> list[float]:
        """Gaps between frames; k frames first seen together share the gap evenly."""
        out = []
        for (t0, f0), (t1, f1) in zip(self.seen, self.seen[1:]):
            k = f1 - f0
            out += [(t1 - t0) * 1000 / k] * k
        return out


@dataclass
class ProcSample:
    cpu_s: float = 0.0  # utime + stime at the last sample
    life_s: float = 0.0  # since the process started, at the last sample
    rss_kib: list[int] = field(default_factory=list)
    hwm_kib: int = 0


def boot_uptime() -> float:
    with open("/proc/uptime") as f:
        return float(f.read().split()[0])


def sample_proc(pid: int, into: ProcSample) -> None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/status") as f:
            status = f.read()
        uptime = boot_uptime()
    except (OSError, IndexError):
        return  # gone
    if fields[0] == "Z":
        return
    # fields[0] is field 3 of proc(5): utime is 14, stime 15, starttime 22.
    into.cpu_s = (int(fields[11]) + int(fields[12])) / TICKS
    into.life_s = max(1e-3, uptime - int(fields[19]) / TICKS)
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            into.rss_kib.append(int(line.split()[1]))
        elif line.startswith("VmHWM:"):
            into.hwm_kib = max(into.hwm_kib, int(line.split()[1]))


def node_pids(run_dir: Path) -> dict[int, int]:
    out = {}
    for pid_file in (run_dir / "nodes").glob("*/pid"):
        try:
            out[int(pid_file.parent.name)] = int(pid_file.read_text().strip())
        except (OSError, ValueError):
            pass
    return out
