#!/usr/bin/env python3
"""Run the deterministic Raft simulator over many seeds.

    python scripts/simulate.py --seeds 2000 [--start 0] [--no-snapshots] [--no-membership] [--no-amnesia]
                               [--canary NAME] [--nodes N] [--quiet-ticks N] [--fixed-timeout]

Each seed draws a cluster and a fault schedule, checks Raft's safety
properties after every step and liveness after healing, then that a
quiet, jittery phase elects no one.  A violation prints
its seed; `--seeds 1 --start SEED` replays it exactly.  The last line is the
summary: seeds run, violations, seeds per second.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from rafting.sim.canaries import ALL_CANARIES
from rafting.sim.checks import Violation
from rafting.sim.faults import SimOptions, run_seed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=1000, help="how many seeds to run")
    parser.add_argument("--start", type=int, default=0, help="the first seed")
    parser.add_argument("--nodes", type=int, choices=range(1, 8), help="fix the cluster size (default: drawn per seed)")
    parser.add_argument("--no-snapshots", action="store_true", help="never compact logs")
    parser.add_argument("--no-membership", action="store_true", help="never change the membership")
    parser.add_argument("--no-amnesia", action="store_true",
                        help="never lose synced records (the amnesia fault, issue 9 item 1)")
    parser.add_argument("--canary", action="append", default=[], choices=ALL_CANARIES,
                        help="switch on a deliberate bug (repeatable): the run should report violations")
    parser.add_argument("--fault-ticks", type=int, default=SimOptions.fault_ticks)
    parser.add_argument("--quiet-ticks", type=int, default=SimOptions.quiet_ticks,
                        help="fault-free ticks on jittered links after healing, which must elect no one (0: none)")
    parser.add_argument("--fixed-timeout", action="store_true",
                        help="the paper's fixed election timeout instead of the adaptive one (for comparison)")
    parser.add_argument("--verbose", action="store_true", help="print one line per seed")
    args = parser.parse_args(argv)
    # Some seeds run the real DiskStorage, whose recovery warns of every repair.
    logging.basicConfig(level=logging.ERROR)
    options = SimOptions(
        fault_ticks=args.fault_ticks, snapshots=not args.no_snapshots, membership=not args.no_membership,
        canaries=frozenset(args.canary), nodes=args.nodes, amnesia=not args.no_amnesia,
        quiet_ticks=args.quiet_ticks, adaptive_timeout=not args.fixed_timeout,
    )
    violations = elections = committed = 0
    began = time.perf_counter()
    for seed in range(args.start, args.start + args.seeds):
        try:
            result = run_seed(seed, options)
        except Violation as violation:
            violations += 1
            print(f"VIOLATION {violation}  (replay: python scripts/simulate.py --seeds 1 --start {seed})")
            continue
        elections += result.elections
        committed += result.committed
        if args.verbose:
            print(f"seed {seed}: {result.nodes} nodes, {result.elections} elections, "
                  f"{result.committed} committed, faults {result.faults}")
    elapsed = time.perf_counter() - began
    print(f"{args.seeds} seeds run (from {args.start}), {violations} violations, "
          f"{elections} elections, {committed} entries committed, {args.seeds / elapsed:.1f} seeds/s")
    return 1 if violations else 0


if __name__ == "__main__":
    sys.exit(main())
