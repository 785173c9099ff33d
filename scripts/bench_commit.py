#!/usr/bin/env python3
"""Commit latency and throughput of a loopback cluster of real agent processes.

    python scripts/bench_commit.py [--agents 5] [--count 1000] [--fsync always never]
                                   [--payload 100] [--clients 4] [--window 64] [--per-client 2000]
                                   [--seconds S] [--json FILE]

For each fsync policy: start a cluster in a temporary directory, wait for a
leader, then

  sequential   --count proposals one after another (`propose` with wait=True,
               --payload random bytes each) on one kept-open admin connection
               to the leader: p50/p99 of the latency measured inside the
               leader (propose -> applied there) and as seen by the client
               (request written -> answer read, one loopback round trip more);
  concurrent   --clients connections, each doing the same in a loop:
               --clients proposals in flight, committed entries/s;
  pipelined    --clients connections, each keeping --window wait=False
               proposals in flight (--per-client in all) and ending with one
               wait=True proposal, which the leader answers once every entry
               before it is applied: entries/s from the first send to the
               last answer.  With --seconds S the connections keep proposing
               for S seconds instead of --per-client each (the figure
               BENCHMARKS.md sets beside PySyncObj's: many proposers, 10 s).

The formation is stopped after one frame (--frames) so that only the
benchmark's entries are in the log.  Every process is stopped at the end.
The design's target (DESIGN.md): p50 at most 1 ms with fsync on.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rafting.net.admin import AdminClient
from rafting.net.connection import dial
from rafting.net.handshake import ROLE_ADMIN
from rafting.net.packing import pack_map, unpack_map
from benchlib import command_line, interruptible, machine, percentile, write_json
from cluster.testbed.processes import Cluster


async def sequential(c: Cluster, leader: int, count: int, payload: int, warmup: int = 50) -> dict:
    inside, outside = [], []
    async with AdminClient(c.address(leader), c.settings.cluster.cluster_id, c.token, timeout=10) as client:
        for n in range(warmup + count):
            request = {"op": "propose", "data": os.urandom(payload), "wait": True}
            began = time.perf_counter()
            answer = await client.request(request)
            took = (time.perf_counter() - began) * 1000
            if "error" in answer:
                raise RuntimeError(f"propose failed: {answer}")
            if n >= warmup:
                inside.append(answer["latency_ms"])
                outside.append(took)
    return {"count": count, "leader_p50": statistics.median(inside), "leader_p90": percentile(inside, 0.9),
            "leader_p99": percentile(inside, 0.99), "client_p50": statistics.median(outside),
            "client_p90": percentile(outside, 0.9), "client_p99": percentile(outside, 0.99)}


async def concurrent(c: Cluster, leader: int, clients: int, per_client: int, payload: int) -> float:
    async def one() -> None:
        async with AdminClient(c.address(leader), c.settings.cluster.cluster_id, c.token, timeout=10) as client:
            for _ in range(per_client):
                answer = await client.request({"op": "propose", "data": os.urandom(payload), "wait": True})
                if "error" in answer:
                    raise RuntimeError(f"propose failed: {answer}")

    began = time.perf_counter()
    await asyncio.gather(*(one() for _ in range(clients)))
    return clients * per_client / (time.perf_counter() - began)


async def pipelined(c: Cluster, leader: int, clients: int, window: int, per_client: int, payload: int,
                    seconds: float | None = None) -> float:
    """Entries/s with `window` proposals in flight on each connection: `per_client`
    of them each, or as many as fit in `seconds`, the last one waited for."""
    end = time.perf_counter() + seconds if seconds else None
    total = 0

    async def one() -> None:
        nonlocal total
        conn, _ = await dial(c.address(leader), cluster_id=c.settings.cluster.cluster_id, token=c.token,
                             role=ROLE_ADMIN, node_id=None)
        last = pack_map({"op": "propose", "data": os.urandom(payload), "wait": True, "timeout": 60.0})
        try:
            pool = max(1, min(per_client, 4096) - 1)
            requests = [pack_map({"op": "propose", "data": os.urandom(payload)}) for _ in range(pool)]
            count = per_client if end is None else None
            sent = answered = 0
            closed = False
            while not closed or answered < sent:
                # Refill the window in one write (the client's own cost per
                # proposal stays small: it shares the two cores with the nodes).
                batch = []
                while not closed and sent - answered < window:
                    done = sent == count - 1 if count is not None else time.perf_counter() >= end
                    batch.append(last if done else requests[sent % len(requests)])
                    sent += 1
                    closed = done
                if batch:
                    conn.write_frames(batch)
                    await conn.drain()
                while True:  # every answer already here, then refill
                    frame = await conn.read_frame()
                    if frame is None:
                        raise RuntimeError("the leader hung up")
                    answer = unpack_map(frame, RuntimeError, "answer")
                    if "error" in answer:
                        raise RuntimeError(f"propose failed: {answer}")
                    answered += 1
                    if not conn.frames_ready:
                        break
            total += answered
        finally:
            conn.abort()

    began = time.perf_counter()
    await asyncio.gather(*(one() for _ in range(clients)))
    return total / (time.perf_counter() - began)


def workdir(keep: Path | None, name: str):
    if keep is None:
        return tempfile.TemporaryDirectory(prefix=f"bench-commit-{name}-")
    return contextlib.nullcontext(keep / name)


LEADER_CHANGES = 3  # a measurement interrupted by an election is started again on the new leader, this often


def on_leader(c: Cluster, what: str, measure, changes: list[str]):
    """measure(leader) on the current leader; when the leadership moves under
    it (a proposal refused: not the leader), note it and measure again."""
    while True:
        leader = c.wait_leader(timeout=60)
        try:
            return measure(leader)
        except RuntimeError as exc:
            if "not the leader" not in str(exc) or len(changes) >= LEADER_CHANGES:
                raise
            changes.append(f"leader {leader} lost its leadership during the {what} measurement: {exc}")
            print(f"  (measuring again: {changes[-1]})", flush=True)


def bench(fsync: str, args: argparse.Namespace) -> dict:
    with workdir(args.keep, fsync) as tmp, \
            Cluster(Path(tmp), args.agents, cluster={"fsync": fsync, "frames": args.frames}) as c:
        c.start()
        leader = c.wait_leader(timeout=60)
        c.wait_until(lambda: c.status(leader)["frame"] >= args.frames, "the formation to settle", 20)
        changes: list[str] = []
        out = on_leader(c, "sequential", lambda ld: asyncio.run(sequential(c, ld, args.count, args.payload)), changes)
        out["concurrent"] = None if args.no_concurrent else on_leader(c, "concurrent", lambda ld: asyncio.run(
            concurrent(c, ld, args.clients, max(1, args.count // args.clients), args.payload)), changes)
        out["pipelined"] = on_leader(c, "pipelined", lambda ld: asyncio.run(
            pipelined(c, ld, args.clients, args.window, args.per_client, args.payload, args.seconds)), changes)
        leader = c.wait_leader(timeout=60)
        st = c.statuses()
        out["terms"] = sorted({s["term"] for s in st.values()})
        out["leader_kept"] = not changes and all(s["leader"] == leader for s in st.values())
        out["leader_changes"] = changes
        c.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--count", type=int, default=1000, help="sequential proposals (after 50 of warm-up)")
    parser.add_argument("--payload", type=int, default=100, help="bytes per proposal")
    parser.add_argument("--fsync", nargs="+", default=["always", "never"], choices=["always", "never"])
    parser.add_argument("--clients", type=int, default=4, help="concurrent admin connections")
    parser.add_argument("--window", type=int, default=64, help="pipelined proposals in flight per connection")
    parser.add_argument("--per-client", type=int, default=2000, help="pipelined proposals per connection")
    parser.add_argument("--seconds", type=float, help="pipelined: propose for this long instead of --per-client each")
    parser.add_argument("--no-concurrent", action="store_true", help="skip the concurrent wait=True measurement")
    parser.add_argument("--frames", type=int, default=1, help="frames the formation runs before it stops")
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="run in DIR and keep it (default: a temporary directory)")
    args = parser.parse_args(argv)
    interruptible()
    cmdline = command_line(argv)
    print(f"command: {cmdline}")
    print(f"{args.agents} nodes on 127.0.0.1, {args.payload}-byte proposals, {os.cpu_count()} cores")
    rows, errors = {}, {}
    for fsync in args.fsync:
        try:
            rows[fsync] = bench(fsync, args)
        except (RuntimeError, AssertionError) as exc:  # a failed proposal (the leader changed), procs.Timeout
            errors[fsync] = f"{type(exc).__name__}: {exc}"
            print(f"fsync {fsync}: FAILED: {errors[fsync]}")
    print()
    print(f"{'fsync':<8}{'leader p50':>12}{'leader p99':>12}{'client p50':>12}{'client p99':>12}"
          f"{'concurrent':>14}{'pipelined':>14}  terms")
    print(f"{'':<8}{'ms':>12}{'ms':>12}{'ms':>12}{'ms':>12}{f'{args.clients} x wait/s':>14}"
          f"{f'{args.clients}x{args.window} /s':>14}")
    for fsync, r in rows.items():
        print(f"{fsync:<8}{r['leader_p50']:>12.3f}{r['leader_p99']:>12.3f}{r['client_p50']:>12.3f}"
              f"{r['client_p99']:>12.3f}{r['concurrent'] or 0:>14,.0f}{r['pipelined']:>14,.0f}  {r['terms']}"
              f"{'' if r['leader_kept'] else '  (leader changed!)'}")
    write_json(args.json, {"command": cmdline, "machine": machine(), "agents": args.agents, "payload": args.payload,
                           "clients": args.clients, "window": args.window, "seconds": args.seconds, "fsync": rows,
                           "errors": errors})
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
