#!/usr/bin/env python3
"""What a node's Raft rows cost it (rafting/agent/raft_rows.py, issue 20 item 5).

    PYTHONPATH=$PWD python scripts/bench_raft_rows.py [--rows 20000]

Steady state costs no row at all (a heartbeat or an accepted append
observes nothing: tests/raft/test_observations.py); the per-frame cost of
the plumbing is what scripts/profile_follower.py measures, run on this tree
and on one without it.  This measures the two costs a storm adds, on the
process's CPU clock: a row written (observation -> words -> one events.csv
row, written and flushed, as Telemetry does it), and a row the limit holds
back (counted only).  At most BURST + 1 rows of a type are written a second
on a node, so a storm costs at most that many written rows a second a type,
and a held row each observation beyond.  Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rafting.agent.raft_rows import BURST, RaftRows
from rafting.raft.observations import AppendRejected
from rafting.records import EventLog


def per_row_us(rows: int, held: bool) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        log = EventLog(Path(tmp) / "events.csv")
        write = lambda kind, detail, term: log.write(kind, 7, 3, "127.0.0.1:4324", term, detail)  # noqa: E731
        # A clock that never moves keeps one window open: every row past the burst is held.
        # One that moves a window a row opens a new window for each: every row is written.
        clock = (lambda: 0.0) if held else iter(range(10 ** 9)).__next__
        limiter = RaftRows(write, clock=clock, burst=BURST, window_s=1.0)
        observations = [[AppendRejected(2, 4, 12 + n, 4, None, 10)] for n in range(rows)]
        began = time.process_time()
        for obs in observations:
            limiter.observed(obs)
        spent = time.process_time() - began
        log.close()
    return spent / rows * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20000)
    args = parser.parse_args()
    print(json.dumps({
        "command": f"bench_raft_rows.py --rows {args.rows}",
        "burst_per_s_per_type": BURST,
        "written_row_cpu_us": round(per_row_us(args.rows, held=False), 2),
        "held_row_cpu_us": round(per_row_us(args.rows, held=True), 2),
    }, indent=1))


if __name__ == "__main__":
    main()
