"""`rafting-cluster logs [-f] [ID...]`: the nodes' and the supervisor's logs as one.

Every line of nodes/<id>/node.log and supervisor.log opens with its time
(`2026-12-15 09:42:13,904`, logging's asctime); the lines are merged by that
time and printed behind the name of the process that wrote them, as
`docker compose logs` does.  A line without a time (a traceback's
continuation) keeps the time of the line before it in its file.  With
`follow`, new lines are printed as they are written -- and from nodes that
join meanwhile -- until the run's supervisor and nodes are gone.
"""

from __future__ import annotations

import heapq
import re
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterator, TextIO

from cluster.rundir import RunDir, alive

STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")
FORMAT = "%(asctime)s supervisor %(levelname)s %(name)s: %(message)s"
"""The supervisor's log lines, stamped like the nodes' (rafting/node_cli.py)."""

POLL_S = 0.2


@dataclass
class Source:
    name: str
    path: Path
    offset: int = 0
    last: float = 0.0
    partial: str = field(default="")

    def read(self) -> list[tuple[float, str, str]]:
        """The complete lines written since the last read, as (time, name, line)."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return []
        self.offset += len(data)
        text = self.partial + data.decode("utf-8", errors="replace")
        lines = text.split("\n")
        self.partial = lines.pop()  # after the last newline: not complete yet
        out = []
        for line in lines:
            m = STAMP.match(line)
            if m:
                try:
                    self.last = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
                except ValueError:
                    pass
            out.append((self.last, self.name, line))
        return out


def sources(run: RunDir, wanted: set[str] | None, known: dict[str, Source]) -> list[Source]:
    """Every log of the run (the ones asked for), new ones added to `known`."""
    names = [("supervisor", run.path / "supervisor.log")]
    names += [(f"node {n}", run.node_dir(n) / "node.log") for n in run.node_ids()]
    for name, path in names:
        key = name.split()[-1]
        if wanted and key not in wanted and name not in wanted:
            continue
        if name not in known and path.exists():
            known[name] = Source(name, path)
    return list(known.values())


def width(known: dict[str, Source]) -> int:
    return max([len(n) for n in known] + [len("supervisor")])


def show(lines: Iterator[tuple[float, str, str]], pad: int, out: TextIO) -> None:
    for _, name, line in lines:
        out.write(f"{name:<{pad}} | {line}\n")
    out.flush()


def logs(run: RunDir, ids: list[str], follow: bool = False, out: TextIO = sys.stdout,
         running: Callable[[], bool] | None = None) -> int:
    wanted = set(ids) or None
    known: dict[str, Source] = {}
    batch = [s.read() for s in sources(run, wanted, known)]
    if not known:
        raise FileNotFoundError(f"no logs in {run.path}" + (f" for {' '.join(ids)}" if ids else ""))
    show(heapq.merge(*batch, key=lambda t: t[0]), width(known), out)
    if not follow:
        return 0
    running = running or (lambda: _anything_running(run))
    while True:
        still = running()
        time.sleep(POLL_S)
        batch = [s.read() for s in sources(run, wanted, known)]
        show(heapq.merge(*batch, key=lambda t: t[0]), width(known), out)
        if not still:
            return 0


def _anything_running(run: RunDir) -> bool:
    return run.supervisor_pid() is not None or any(alive(run.pid(n)) for n in run.node_ids())
