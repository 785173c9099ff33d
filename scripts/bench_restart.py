#!/usr/bin/env python3
"""Restart and failover times of a loopback cluster of real agent processes.

    python scripts/bench_restart.py [--agents 5] [--repeat 10] [--restarts N] [--signals KILL STOP]
                                    [--poll-ms 2] [--fsync always] [--raft KEY=VALUE ...] [--json FILE]

restart    kill -9 a follower, start it again at once, and time
           (a) from just before the Popen to the node's `first-append` event
               (the first AppendEntries from the leader it accepted; wall
               clock, events.csv) -- split into exec -> `start` event
               (interpreter, imports, recovery, listen) and the rest;
           (b) the node's own "ms after start" in that event's detail (from
               its Agent being made, so without the interpreter's start-up).
failover   kill -9 (or SIGSTOP, --signals) the leader and time until another
           node reports role leader (polled, and the `leader` event's own time
           stamp) and until the frame advances past the last frame at the kill
           (polled: the next committed frame).  A killed node is restarted, a
           stopped one continued, and all caught up before the next round.

The formation runs at its default 10 Hz throughout.  At the end the run's
events are checked for elections nobody caused: every `leader` term beyond
the first should belong to an injected failover.  Every process is stopped.
The design's targets (DESIGN.md): failover median <= 200 ms, p99 <= 400 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

from rafting.net.admin import AdminClient
from rafting.net.errors import NetError
from benchlib import command_line, interruptible, machine, raft_overrides, spread, spread_line, write_json
from cluster.testbed.processes import Cluster


def events(c: Cluster, node: int, kind: str, after: float) -> list[dict]:
    return [r for r in c.rows(node, "events.csv") if r["type"] == kind and float(r["wall_time"]) >= after]


def caught_up(c: Cluster, leader: int) -> bool:
    st = c.statuses()
    return (len(st) == len(c.ids) and st.get(leader, {}).get("role") == "leader"
            and all(s["applied"] >= st[leader]["commit"] - 2 and s["leader"] == leader for s in st.values()))


def restart_round(c: Cluster, node: int) -> dict:
    c.kill(node, signal.SIGKILL)
    c.procs[node].wait(5)
    c.start_node(node)
    popen = c.popen_wall[node]
    first = c.wait_until(lambda: events(c, node, "first-append", popen), f"node {node}'s first-append", 20)[0]
    start = events(c, node, "start", popen)[0]
    own = float(re.match(r"([\d.]+) ms after start", first["detail"])[1])
    return {"to_first_append": (float(first["wall_time"]) - popen) * 1000,
            "to_start_event": (float(start["wall_time"]) - popen) * 1000, "own": own}


async def watch_failover(c: Cluster, survivors: list[int], old_term: int, frame: int, poll: float,
                         timeout: float = 10.0) -> tuple[float | None, float | None]:
    """Seconds from now until a survivor leads in a later term, and until
    one has applied a frame after `frame`."""
    clients = {i: AdminClient(c.address(i), c.settings.cluster.cluster_id, c.token, timeout=0.5) for i in survivors}

    async def ask(i: int) -> dict | None:
        try:
            return await clients[i].request({"op": "status"})
        except NetError:
            return None

    began = time.monotonic()
    t_leader = t_frame = None
    first = True
    try:
        while (t_leader is None or t_frame is None) and time.monotonic() - began < timeout:
            answers = [s for s in await asyncio.gather(*(ask(i) for i in survivors)) if s]
            now = time.monotonic() - began
            if first:
                # A frame the old leader committed in its last moments is not the next one.
                frame = max([frame] + [s["frame"] for s in answers])
                first = False
            for s in answers:
                if t_leader is None and s["role"] == "leader" and s["term"] > old_term:
                    t_leader = now
                if t_frame is None and s["frame"] > frame:
                    t_frame = now
            await asyncio.sleep(poll)
    finally:
        for client in clients.values():
            await client.close()
    return t_leader, t_frame


def failover_round(c: Cluster, poll: float, sig: int = signal.SIGKILL) -> dict:
    leader = c.wait_leader(timeout=10)
    c.wait_until(lambda: caught_up(c, leader), "every node caught up", 60)
    st = c.status(leader)
    survivors = [i for i in c.ids if i != leader]
    wall = time.time()
    c.kill(leader, sig)
    t_leader, t_frame = asyncio.run(watch_failover(c, survivors, st["term"], st["frame"], poll))
    elected = [float(r["wall_time"]) for i in survivors for r in events(c, i, "leader", wall)]
    out = {"killed": leader, "leader_polled": t_leader and t_leader * 1000, "frame": t_frame and t_frame * 1000,
           "leader_event": (min(elected) - wall) * 1000 if elected else None}
    if sig == signal.SIGKILL:
        c.procs[leader].wait(5)
        c.start_node(leader)
        what = "the restarted node to catch up"
    else:
        c.kill(leader, signal.SIGCONT)
        what = "the continued node to catch up"
    try:
        new = c.wait_leader(survivors, timeout=30)
        c.wait_until(lambda: caught_up(c, new), what, 60)
    except AssertionError as exc:  # procs.Timeout
        raise Unrecovered(out, str(exc)) from None
    return out


class Unrecovered(Exception):
    """The cluster did not settle after a failover (its figures are kept)."""

    def __init__(self, measured: dict, why: str) -> None:
        super().__init__(why)
        self.measured = measured


def failover_rounds(c: Cluster, sig: int, rounds: int, poll: float) -> tuple[list[dict], str | None]:
    """Up to `rounds` failovers; stops early, saying why, if the cluster does not settle after one."""
    out = []
    for _ in range(rounds):
        try:
            out.append(failover_round(c, poll, sig))
        except Unrecovered as exc:
            out.append(exc.measured)
            return out, f"stopped after {len(out)} of {rounds} rounds: {exc}"
    return out, None


def leader_terms(c: Cluster) -> tuple[dict[int, set[int]], int]:
    """term -> nodes that reported leading in it, and the candidate events, from every events.csv."""
    terms: dict[int, set[int]] = {}
    candidates = 0
    for i in c.ids:
        for r in c.rows(i, "events.csv"):
            if r["type"] == "leader":
                terms.setdefault(int(r["term"]), set()).add(int(r["node"]))
            candidates += r["type"] == "candidate"
    return terms, candidates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=10, help="failover rounds per signal")
    parser.add_argument("--restarts", type=int, help="follower restart rounds (default: --repeat)")
    parser.add_argument("--signals", nargs="+", default=["KILL"], choices=["KILL", "STOP"],
                        help="how the leader is failed (default: KILL)")
    parser.add_argument("--poll-ms", type=float, default=2.0, help="pause between status polls in a failover")
    parser.add_argument("--fsync", default="always", choices=["always", "never"])
    parser.add_argument("--raft", nargs="+", default=[], metavar="KEY=VALUE",
                        help="[raft] settings (heartbeat_ms=20 election_min_ms=60 adaptive_timeout=false ...)")
    parser.add_argument("--json", type=Path, help="write every round's figures here")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="run in DIR and keep it (default: a temporary directory)")
    args = parser.parse_args(argv)
    interruptible()
    restarts = args.repeat if args.restarts is None else args.restarts
    cmdline = command_line(argv)
    print(f"command: {cmdline}")
    raft = raft_overrides(args.raft)
    print(f"{args.agents} nodes on 127.0.0.1, fsync {args.fsync}, [raft] {raft or 'defaults'}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")

    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-restart-")
    with keep as tmp, Cluster(Path(tmp), args.agents, cluster={"fsync": args.fsync}, raft=raft) as c:
        c.start()
        began = time.time()
        leader = c.wait_leader(timeout=60)
        c.wait_until(lambda: caught_up(c, leader), "every node caught up", 60)

        rounds = []
        for n in range(restarts):
            followers = [i for i in c.ids if i != leader]
            rounds.append(restart_round(c, followers[n % len(followers)]))
            c.wait_until(lambda: caught_up(c, leader), "the restarted node to catch up", 20)
        restart_terms = sorted({int(r["term"]) for i in c.ids for r in events(c, i, "leader", began)})

        failovers, aborted = {}, {}
        for name in args.signals:
            failovers[name], why = failover_rounds(c, getattr(signal, f"SIG{name}"), args.repeat, args.poll_ms / 1000)
            if why:
                aborted[name] = why
                break  # the cluster is not in a state to measure anything else
        terms, candidates = leader_terms(c)
        c.stop()

    if rounds:
        print()
        print("follower kill -9 + restart")
        print(spread_line("(a) Popen -> first-append event", [r["to_first_append"] for r in rounds]))
        print(spread_line("    of which Popen -> start event", [r["to_start_event"] for r in rounds]))
        print(spread_line("(b) node's own 'ms after start'", [r["own"] for r in rounds]))
        print(f"    leader terms while restarting followers: {restart_terms} (one term: no election)")
    injected = sum(len(v) for v in failovers.values())
    for name, rows in failovers.items():
        print()
        print(f"leader SIG{name} (failover)")
        print(spread_line("kill -> another node polled as leader", [f["leader_polled"] for f in rows]))
        print(spread_line("kill -> its `leader` event", [f["leader_event"] for f in rows]))
        print(spread_line("kill -> next committed frame (polled)", [f["frame"] for f in rows]))
        print(f"    leaders failed: {[f['killed'] for f in rows]}")
        if name in aborted:
            print(f"    ABORTED: {aborted[name]}")
    extra = len(terms) - 1 - injected
    two = sorted(t for t, who in terms.items() if len(who) > 1)
    print(f"    terms with a leader: {len(terms)} for {injected} failovers "
          f"({'no' if extra <= 0 else extra} unprovoked election{'s' if extra != 1 else ''}); "
          f"candidate events: {candidates}; two leaders in a term: {two or 'never'}")
    write_json(args.json, {
        "command": cmdline, "machine": machine(), "agents": args.agents, "fsync": args.fsync, "raft": raft,
        "load_end": os.getloadavg(),
        "restarts": rounds, "restart_terms": restart_terms,
        "failover": {name: {"trials": rows, "to_leader_ms": spread([f["leader_polled"] for f in rows]),
                            "to_leader_event_ms": spread([f["leader_event"] for f in rows]),
                            "to_next_frame_ms": spread([f["frame"] for f in rows]), "aborted": aborted.get(name)}
                     for name, rows in failovers.items()},
        "terms_with_leader": len(terms), "unprovoked_elections": max(0, extra), "candidate_events": candidates,
        "two_leader_terms": two})
    return 1 if aborted else 0


if __name__ == "__main__":
    sys.exit(main())
