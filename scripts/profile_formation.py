"""What a node's swarm spends per frame for each dynamics model, in one
process: applying a leader's step entry and hashing the state after it (the
digest every node writes to applied.csv for every entry), on the CPU clock
(time.process_time), so a loaded machine bends the figures less.

    PYTHONPATH=$PWD python scripts/profile_formation.py [--agents 200] [--frames 300] [--repeat 3]

Prints one JSON object: for each model, the median over the repeats of the
mean microseconds per frame of `apply` and of `digest`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from rafting.formation import FormationSettings, Swarm, init_command
from rafting.formation.models import MODELS


def measure(dynamics: str, agents: int, frames: int) -> tuple[float, float]:
    s = FormationSettings(dynamics=dynamics)
    swarm = Swarm(s)
    swarm.apply(init_command(range(agents), settings=s))
    apply_s = digest_s = 0.0
    for _ in range(frames):
        command = swarm.next_step_command()
        t0 = time.process_time()
        swarm.apply(command)
        t1 = time.process_time()
        swarm.digest()
        digest_s += time.process_time() - t1
        apply_s += t1 - t0
    return apply_s / frames * 1e6, digest_s / frames * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=200)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    out = {"agents": args.agents, "frames": args.frames, "repeat": args.repeat}
    for name in MODELS:
        runs = [measure(name, args.agents, args.frames) for _ in range(args.repeat)]
        out[name] = {"apply_us": round(statistics.median(a for a, _ in runs), 1),
                     "digest_us": round(statistics.median(d for _, d in runs), 1)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
