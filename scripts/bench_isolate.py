#!/usr/bin/env python3
"""Failover of an isolated leader next to a crashed one, 5 agents in network
namespaces (`up --netns`; needs root).

    python scripts/bench_isolate.py [--repeat 5] [--poll-ms 5]

Each round takes the current leader L away -- `isolate` (its link taken down:
its process runs on, cut off) or `kill` (SIGKILL: its sockets close at once)
-- and measures, on one clock, polling every node's status over the admin
protocol (L itself from inside its own namespace, where it can still be
asked):

    failover = the old leader's last commit -> the new leader's first commit
               (the first commit index beyond the old leader's last one)

For isolation it also records what happened to L's uncommitted entries:
L's last log index when it stepped down versus its commit index, and, after
the heal, whether those indexes now hold entries of the new leader's term
(§5.3: the new leader's log wins; L's entries are truncated, never applied).
Every process, namespace and link is removed at the end.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from cluster.cli.control import ask_supervisor
from rafting.net.admin import AdminClient
from rafting.records import read_rows
from cluster.testbed.processes import wait_for
from cluster.testbed.namespaces import UNAVAILABLE, NetnsCluster, inside


class Poller:
    """Polls some nodes' status every `period` s from the calling thread's
    namespace; keeps (time, status) samples."""

    def __init__(self, c: NetnsCluster, nodes, period: float) -> None:
        self.c, self.nodes, self.period = c, list(nodes), period
        self.samples: dict[int, list[tuple[float, dict]]] = {n: [] for n in self.nodes}
        self.stop = threading.Event()

    async def _run(self) -> None:
        clients = {n: AdminClient(self.c.address(n), self.c.settings.cluster.cluster_id, self.c.token, timeout=0.2)
                   for n in self.nodes}

        async def one(n: int) -> None:
            try:
                self.samples[n].append((time.monotonic(), await clients[n].request({"op": "status"})))
            except Exception:
                await clients[n].close()
                clients[n] = AdminClient(self.c.address(n), self.c.settings.cluster.cluster_id, self.c.token,
                                         timeout=0.2)

        while not self.stop.is_set():
            await asyncio.gather(*(one(n) for n in self.nodes))
            await asyncio.sleep(self.period)
        for client in clients.values():
            await client.close()

    def run(self) -> None:
        asyncio.run(self._run())


def start(poller: Poller, namespace: str | None) -> threading.Thread:
    target = (lambda: inside(namespace, poller.run)) if namespace else poller.run
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread


def steady(c: NetnsCluster) -> dict:
    def ok():
        st = c.statuses()
        lead = [s for s in st.values() if s.get("role") == "leader"]
        if len(st) == 5 and len(lead) == 1 and all(s["applied"] >= lead[0]["commit"] - 2 and
                                                   s["leader"] == lead[0]["id"] for s in st.values()):
            return lead[0]
        return None

    return wait_for(ok, "a steady cluster", timeout=30)


def one_round(c: NetnsCluster, mode: str, period: float) -> dict:
    lead = steady(c)
    lid, term = lead["id"], lead["term"]
    others = [n for n in range(5) if n != lid]
    inner, outer = Poller(c, [lid], period), Poller(c, others, period)
    threads = [start(inner, c.namespace(lid)), start(outer, None)]
    time.sleep(0.5)
    t_fault = time.monotonic()
    ask_supervisor(c.run, {"verb": "isolate" if mode == "isolate" else "kill", "node": lid})
    new = wait_for(lambda: (s := c.leader(exclude={lid})) and s["term"] > term and s, "a new leader", timeout=20)
    time.sleep(1.0)  # let the new leader commit a few frames
    inner.stop.set()
    outer.stop.set()
    for t in threads:
        t.join()
    mine = inner.samples[lid]
    before = [(t, s["commit"]) for t, s in mine]
    last_commit = max(s for _, s in before)
    t_last = min(t for t, s in before if s == last_commit)  # when the old leader reached its last commit
    theirs = outer.samples[new["id"]]
    t_first = min(t for t, s in theirs if s.get("role") == "leader" and s["commit"] > last_commit)
    out = {"failover_ms": (t_first - t_last) * 1000, "fault_to_first_ms": (t_first - t_fault) * 1000,
           "old": lid, "new": new["id"], "new_term": new["term"]}
    if mode == "isolate":
        after = [s for t, s in mine if t > t_fault]
        down = [s for s in after if s["role"] != "leader"]
        out["stepdown_ms"] = (min(t for t, s in mine if t > t_fault and s["role"] != "leader") - t_fault) * 1000 \
            if down else None
        out["old_commit"] = max(s["commit"] for s in after)
        out["old_last_index"] = max(s["last_index"] for s in after)
        out["old_term"] = term
        ask_supervisor(c.run, {"verb": "heal"})
        wait_for(lambda: c.status(lid)["commit"] >= out["old_last_index"] + 5, "the old leader to catch up", timeout=30)
        rows = {int(r["index"]): int(r["term"]) for r in read_rows(c.run.node_dir(lid) / "applied.csv")}
        lost = range(out["old_commit"] + 1, out["old_last_index"] + 1)
        out["uncommitted"] = len(lost)
        out["overwritten_by_new_term"] = sum(rows.get(i, 0) > term for i in lost)
    else:
        ask_supervisor(c.run, {"verb": "restart", "node": lid})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--poll-ms", type=float, default=5.0)
    args = parser.parse_args()
    if UNAVAILABLE:
        print(f"bench_isolate: {UNAVAILABLE}", file=sys.stderr)
        return 2
    results: dict[str, list[dict]] = {"isolate": [], "kill": []}
    with tempfile.TemporaryDirectory(prefix="bench-isolate-") as tmp, NetnsCluster(Path(tmp), 5) as c:
        for i in range(args.repeat):
            for mode in ("isolate", "kill"):
                r = one_round(c, mode, args.poll_ms / 1000)
                results[mode].append(r)
                print(f"round {i} {mode:<7} " + " ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}"
                                                      for k, v in r.items()), flush=True)
    for mode, rows in results.items():
        f = sorted(r["failover_ms"] for r in rows)
        print(f"{mode:<7} failover (old leader's last commit -> new leader's first commit): median "
              f"{statistics.median(f):.0f} ms, min {f[0]:.0f}, max {f[-1]:.0f} over {len(f)} rounds")
    iso = results["isolate"]
    print(f"isolate: old leader stepped down after a median {statistics.median(r['stepdown_ms'] for r in iso):.0f} ms; "
          f"uncommitted entries it held: {[r['uncommitted'] for r in iso]}, of which overwritten by the new "
          f"leader's term after the heal: {[r['overwritten_by_new_term'] for r in iso]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
