#!/usr/bin/env python3
"""Explore the crash states of the real storage (rafting/sim/crash_states).

    python scripts/explore_crashes.py [--workload NAME ...] [--soak] [--seed N] [--random N]
                                      [--samples N] [--sector BYTES] [--dir-order prefix|any]

By default it runs the named workloads with the bounded family of crash
states; `--soak` adds seeded random workloads (`--random`, from `--seed`)
and seeded random subsets of every crash point's pending operations
(`--samples`).  It prints the crash states checked, the violations (a few
of each kind) and the seconds taken, and exits 1 if there was any violation.
"""

from __future__ import annotations

import argparse
import logging
import sys

from rafting.sim.crash_states import WORKLOADS, Model, explore, random_workload


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workload", action="append", choices=sorted(WORKLOADS),
                        help="run only this named workload (repeatable)")
    parser.add_argument("--soak", action="store_true", help="add random workloads and random crash states")
    parser.add_argument("--seed", type=int, default=0, help="the first random workload's seed, and the sampler's")
    parser.add_argument("--random", type=int, default=40, help="with --soak: how many random workloads")
    parser.add_argument("--samples", type=int, default=20, help="with --soak: random states per crash point")
    parser.add_argument("--sector", type=int, default=Model.sector, help="bytes a write is atomic in")
    parser.add_argument("--dir-order", choices=("prefix", "any"), default=Model.dir_order,
                        help="prefix: a directory's name operations persist in order (ext4, XFS); "
                             "any: only those on one name do")
    parser.add_argument("--show", type=int, default=3, help="examples printed per kind of violation")
    args = parser.parse_args(argv)
    # Recovery warns of every repair it makes; thousands of them say nothing here.
    logging.basicConfig(level=logging.ERROR)
    workloads = [WORKLOADS[name] for name in args.workload] if args.workload else list(WORKLOADS.values())
    samples = 0
    if args.soak:
        workloads += [random_workload(seed) for seed in range(args.seed, args.seed + args.random)]
        samples = args.samples
    report = explore(workloads, Model(args.sector, args.dir_order), samples=samples, seed=args.seed)
    print(report.summary(show=args.show))
    return 1 if report.violations else 0


if __name__ == "__main__":
    sys.exit(main())
