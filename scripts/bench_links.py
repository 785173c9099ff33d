#!/usr/bin/env python3
"""A loopback cluster over radio-like links (issue 21's targets): needless
elections, commit latency against the physical floor, and failover.

    python scripts/bench_links.py [--agents 5] [--delay-ms 20] [--jitter-ms 10] [--loss 0.05]
                                  [--duration 300] [--kills 20] [--poll-ms 2] [--json FILE] [--keep DIR]

steady     the formation runs at its default 10 Hz for --duration seconds
           with no fault injected: every term with a leader after the first
           is a needless election (a follower gave up on a leader that was
           there, its heartbeats late or lost).  Commit latency is the
           leader's own propose -> applied of each frame (status
           `latency_ms`), set against the physical floor: two one-way delays
           (out to the followers, back) plus one fsync, measured here on the
           run's own disk.
failover   the leader is SIGKILLed --kills times (scripts/bench_restart.py's
           rounds: restarted and caught up before the next), timed from the
           kill to the next committed frame; the issue's bound is 3 x the
           mean round trip plus today's clean-loopback figure (--clean-ms).

Every message between nodes goes through the link model at its sender
(rafting/net/link_model.py); the admin RPC the benchmark polls is not
shaped.  Every process is stopped.  Timeouts are the defaults of the
commit measured (fixed 150-300 ms elections unless the detector has
landed): say which when reporting.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench_restart import caught_up, failover_rounds, leader_terms
from benchlib import command_line, interruptible, machine, spread, spread_line, write_json
from cluster.testbed.processes import Cluster

CLEAN_FAILOVER_MS = 30.0
"""Today's crash failover on clean loopback, median (DESIGN.md): the bound's second term."""


def fsync_ms(directory: Path, samples: int = 50) -> float:
    """Median time of a small write + fsync in `directory` (the nodes' disk)."""
    path = directory / "fsync-probe"
    times = []
    with open(path, "wb") as f:
        for _ in range(samples):
            f.write(b"x" * 256)
            began = time.perf_counter()
            os.fsync(f.fileno())
            times.append((time.perf_counter() - began) * 1000)
    path.unlink()
    return statistics.median(times)


def steady(c: Cluster, duration: float) -> dict:
    """Run `duration` s with no fault; the elections, frames and latencies seen."""
    leader = c.wait_leader(timeout=60)
    c.wait_until(lambda: caught_up(c, leader), "every node caught up", 60)
    first = c.status(leader)
    began = time.monotonic()
    time.sleep(max(0.0, duration))
    elapsed = time.monotonic() - began
    st = c.statuses()
    terms, candidates = leader_terms(c)
    leaders = [i for i, s in st.items() if s["role"] == "leader"]
    now = max((s for s in st.values()), key=lambda s: s["frame"])
    latency = max((s.get("latency_ms") or {} for s in st.values()), key=lambda lat: lat.get("count", 0))
    links = {i: s.get("links", {}).get("peers", {}) for i, s in st.items()}
    lost = sum(p["lost"] for peers in links.values() for p in peers.values())
    delayed = sum(p["delayed"] for peers in links.values() for p in peers.values())
    return {"seconds": elapsed, "frames": now["frame"] - first["frame"],
            "frames_per_second": (now["frame"] - first["frame"]) / elapsed if elapsed else None,
            "terms_with_leader": len(terms), "needless_elections": len(terms) - 1, "candidate_events": candidates,
            "leader_at_end": leaders, "commit_latency_ms": latency, "messages_lost": lost,
            "messages_delayed": delayed, "lost_share": lost / (lost + delayed) if lost + delayed else None}


def section(data: dict | None) -> list[str]:
    """The BENCHMARKS.md section of one run's JSON (scripts/bench_all.py writes it)."""
    if not data:
        return []
    lk, calm, fo = data["links"], data["steady"], data["failover"]
    lat, spreadf = calm.get("commit_latency_ms") or {}, fo.get("to_next_frame_ms") or {}
    head = f"{data['agents']} nodes, {lk['delay_ms']:g} ± {lk['jitter_ms']:g} ms, {lk['loss'] * 100:g} % loss"
    out = [f"## Links like radio ({head}, formation at 10 Hz; issue 21)", "",
           "Every message between nodes is delayed, jittered and dropped at its sender (rafting/net/link_model.py); "
           "the timeouts are the commit's own (fixed 150–300 ms elections unless an adaptive detector has landed).",
           "", "| figure | measured | target |", "|---|---|---|",
           f"| needless elections in {calm['seconds']:.0f} s with no fault ({calm['frames']} frames, "
           f"{calm['frames_per_second']:.2f}/s) | {calm['needless_elections']} | 0 |",
           f"| messages lost at the senders | {calm['messages_lost']} "
           f"({(calm['lost_share'] or 0) * 100:.1f} % of those judged) | {lk['loss'] * 100:g} % |"]
    if lat:
        out.append(f"| commit p50 / p90 / p99 (leader: propose -> applied) | {lat['p50']:.1f} / {lat['p90']:.1f} / "
                   f"{lat['p99']:.1f} ms (n={lat['count']}) | reported against the floor: {data['floor_ms']:.1f} ms "
                   f"= 2 × {lk['delay_ms']:g} ms + fsync {data['fsync_ms']:.2f} ms |")
    if spreadf.get("n"):
        held = spreadf["median"] <= fo["bound_ms"]
        out.append(f"| failover, leader SIGKILL × {spreadf['n']} -> next committed frame, median / p90 / max | "
                   f"{spreadf['median']:.0f} / {spreadf['p90']:.0f} / {spreadf['max']:.0f} ms | ≤ {fo['bound_ms']:g} ms "
                   f"(3 × the mean round trip {data['mean_rtt_ms']:g} ms + today's clean figure): "
                   f"{'held' if held else '**not held**'} |")
    m = data.get("machine") or {}
    out += ["", f"Measured by `{data['command']}` on {m.get('date_utc', '?')}, commit {m.get('commit', '?')}"
            f"{' (with uncommitted changes)' if m.get('dirty') else ''}, load average (1/5/15 min) "
            f"{' / '.join(f'{x:.1f}' for x in m.get('loadavg') or ()) or '?'}.", ""]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--delay-ms", type=float, default=20.0)
    parser.add_argument("--jitter-ms", type=float, default=10.0)
    parser.add_argument("--loss", type=float, default=0.05)
    parser.add_argument("--link-seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=300.0, help="seconds of the steady phase (the target: 300)")
    parser.add_argument("--kills", type=int, default=20, help="leader SIGKILLs of the failover phase (0: none)")
    parser.add_argument("--poll-ms", type=float, default=2.0, help="pause between status polls in a failover")
    parser.add_argument("--clean-ms", type=float, default=CLEAN_FAILOVER_MS,
                        help="today's clean-loopback failover median, the bound's second term")
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="run in DIR and keep it (default: a temporary directory)")
    args = parser.parse_args(argv)
    interruptible()
    cmdline = command_line(argv)
    links = {"delay_ms": args.delay_ms, "jitter_ms": args.jitter_ms, "loss": args.loss, "link_seed": args.link_seed}
    print(f"command: {cmdline}")
    print(f"{args.agents} nodes on 127.0.0.1, links {args.delay_ms:g} ± {args.jitter_ms:g} ms, loss {args.loss:g}, "
          f"default timing, {os.cpu_count()} cores")

    where = machine()  # before the run: its load is other work's, not this run's
    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-links-")
    with keep as tmp, Cluster(Path(tmp), args.agents, links=links) as c:
        floor_fsync = fsync_ms(c.run.path)
        c.start()
        calm = steady(c, args.duration)
        failovers, why = failover_rounds(c, signal.SIGKILL, args.kills, args.poll_ms / 1000) if args.kills else ([], None)
        terms, candidates = leader_terms(c)
        c.stop()

    rtt = 2 * args.delay_ms  # the mean round trip: jitter is symmetric about the delay
    floor = rtt + floor_fsync
    lat = calm["commit_latency_ms"]
    print()
    print(f"steady, {calm['seconds']:.0f} s, no fault injected: {calm['frames']} frames "
          f"({calm['frames_per_second']:.2f}/s)")
    print(f"    needless elections: {calm['needless_elections']} ({calm['terms_with_leader']} terms with a leader, "
          f"{calm['candidate_events']} candidate events)")
    share = calm["lost_share"]
    print(f"    messages lost at the senders: {calm['messages_lost']} "
          f"({share * 100:.1f} % of those judged)" if share is not None else "    no message judged")
    if lat:
        print(f"    commit p50 {lat['p50']:.1f} ms, p90 {lat['p90']:.1f}, p99 {lat['p99']:.1f} (n={lat['count']}); "
              f"physical floor {floor:.1f} ms = 2 x {args.delay_ms:g} ms + fsync {floor_fsync:.2f} ms")
    bound = 3 * rtt + args.clean_ms
    if failovers:
        frames = [f["frame"] for f in failovers]
        injected = len(failovers)
        extra = len(terms) - calm["terms_with_leader"] - injected
        print()
        print(f"leader SIGKILL x {injected} (failover)")
        print(spread_line("kill -> another node polled as leader", [f["leader_polled"] for f in failovers]))
        print(spread_line("kill -> next committed frame (polled)", frames))
        med = spread(frames).get("median")
        print(f"    bound 3 x {rtt:g} ms + {args.clean_ms:g} ms = {bound:g} ms: "
              f"{'held' if med is not None and med <= bound else 'NOT held'}")
        print(f"    elections beyond the injected failovers: {max(0, extra)}")
        if why:
            print(f"    ABORTED: {why}")
    write_json(args.json, {
        "command": cmdline, "machine": where, "agents": args.agents, "links": links,
        "steady": calm, "fsync_ms": floor_fsync, "floor_ms": floor, "mean_rtt_ms": rtt,
        "failover": {"trials": failovers, "to_next_frame_ms": spread([f["frame"] for f in failovers]),
                     "to_leader_ms": spread([f["leader_polled"] for f in failovers]), "bound_ms": bound,
                     "aborted": why},
        "terms_with_leader": len(terms), "candidate_events": candidates})
    return 1 if why else 0


if __name__ == "__main__":
    sys.exit(main())
