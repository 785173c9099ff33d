#!/usr/bin/env python3
"""Needless elections in a quiet run: a loopback cluster of real agent
processes, no fault injected, while other processes burn CPU.

    python scripts/bench_quiet.py [--agents 5] [--seconds 300] [--burners 1]
                                  [--raft KEY=VALUE ...] [--json FILE]

It starts the agents (formation at its default 10 Hz), waits for the first
leader and for every node to catch up, then starts `burners` processes that
each spin one core (`while True: pass`) and lets the cluster run for
`seconds`.  Every election after the first is a needless one (nothing was
failed): counted from every node's events.csv as terms with a leader, beside
the `candidate` events (a node that campaigned, Pre-Vote included) and the
frames node 0 applied.  The load average is sampled every second (the
machine is shared: say how loaded it was).  Every process it starts -- the
agents and the burners -- is stopped by pid at the end.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import command_line, interruptible, machine, raft_overrides, stop_pids, write_json
from bench_restart import caught_up, leader_terms
from cluster.testbed.processes import Cluster

BURN = "while True: pass"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=300.0, help="how long the quiet run lasts")
    parser.add_argument("--burners", type=int, default=1, help="processes spinning a core meanwhile")
    parser.add_argument("--raft", nargs="+", default=[], metavar="KEY=VALUE",
                        help="[raft] settings (heartbeat_ms=20 election_min_ms=60 adaptive_timeout=false ...)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args(argv)
    interruptible()
    cmdline = command_line(argv)
    raft = raft_overrides(args.raft)
    print(f"command: {cmdline}")
    print(f"{args.agents} nodes on 127.0.0.1, [raft] {raft or 'defaults'}, {args.burners} burner(s), "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} before")
    burners: list[subprocess.Popen] = []
    loads: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-quiet-") as tmp, Cluster(Path(tmp), args.agents, raft=raft) as c:
        try:
            c.start()
            leader = c.wait_leader(timeout=60)
            c.wait_until(lambda: caught_up(c, leader), "every node caught up", 60)
            before, _ = leader_terms(c)
            first_frame = c.status(0)["frame"]
            burners = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(args.burners)]
            began = time.monotonic()
            while time.monotonic() - began < args.seconds:
                time.sleep(1.0)
                loads.append(os.getloadavg()[0])
            frames = c.status(0)["frame"] - first_frame
            elapsed = time.monotonic() - began
        finally:
            stop_pids(procs=burners)
        terms, candidates = leader_terms(c)
        c.stop()
    needless = len(terms) - len(before)
    two = sorted(t for t, who in terms.items() if len(who) > 1)
    print(f"quiet run of {elapsed:.0f} s: {needless} needless election(s) (terms with a leader: "
          f"{sorted(before)} before, {sorted(terms)} after); candidate events: {candidates}; "
          f"two leaders in a term: {two or 'never'}")
    print(f"node 0 applied {frames} frames ({frames / elapsed:.2f}/s); load average (1 min) during: "
          f"min {min(loads):.1f}, mean {sum(loads) / len(loads):.1f}, max {max(loads):.1f}")
    write_json(args.json, {"command": cmdline, "machine": machine(), "agents": args.agents, "raft": raft,
                           "burners": args.burners, "seconds": elapsed, "needless_elections": needless,
                           "candidate_events": candidates, "frames": frames, "two_leader_terms": two,
                           "load_1min": {"min": min(loads), "mean": sum(loads) / len(loads), "max": max(loads)}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
