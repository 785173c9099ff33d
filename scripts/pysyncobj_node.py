#!/usr/bin/env python3
"""One PySyncObj node for the side-by-side benchmark (scripts/bench_pysyncobj.py).

    python scripts/pysyncobj_node.py --self 127.0.0.1:P --partners H:P ... --control PORT
                                     [--no-batch] [--frames] [--exit-with-parent PID]

The replicated object holds a frame counter and a count of benchmark
entries.  With --frames the node drives frames the way our agents do (agent.py
`_frames`): it looks ten times a period (100 ms) and, while it leads and its
last frame is applied (or a second old), proposes the next one -- so a new
leader proposes at once.  A line-JSON server on 127.0.0.1:--control answers
`status`, and runs the in-process measurements (`sequential`, `throughput`)
in this process, where PySyncObj's callers live.  PySyncObj keeps its log in
memory (no journalFile) and never fsyncs.  The node exits within 0.25 s of
its parent's death (--exit-with-parent), so no node outlives the benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import socketserver
import statistics
import threading
import time

from pysyncobj import FAIL_REASON, SyncObj, SyncObjConf, replicated

PERIOD_S = 0.1


class Frames(SyncObj):
    def __init__(self, self_addr: str, partners: list[str], conf: SyncObjConf) -> None:
        super().__init__(self_addr, partners, conf=conf)
        self.frame = 0
        self.entries = 0

    @replicated
    def next_frame(self, n: int) -> int:
        if n == self.frame + 1:
            self.frame = n
        return self.frame

    @replicated
    def put(self, data: bytes) -> int:
        self.entries += 1
        return self.entries


def drive_frames(obj: Frames, stop: threading.Event) -> None:
    proposed, proposed_at, started = -1, 0.0, 0.0
    while not stop.wait(PERIOD_S / 10):
        if not obj._isLeader():
            continue
        now = time.monotonic()
        if proposed > obj.frame and now - proposed_at < 1.0:
            continue
        if now - started < PERIOD_S:
            continue
        started = now if now - started > 2 * PERIOD_S else started + PERIOD_S
        proposed, proposed_at = obj.frame + 1, now
        obj.next_frame(proposed)


def sequential(obj: Frames, count: int, payload: int, warmup: int = 20) -> dict:
    """Propose one entry after another and wait until each is applied here."""
    out = []
    for n in range(warmup + count):
        began = time.perf_counter()
        obj.put(os.urandom(payload), sync=True, timeout=10)
        if n >= warmup:
            out.append((time.perf_counter() - began) * 1000)
    return {"samples_ms": out}


def throughput(obj: Frames, seconds: float, proposers: int, window: int, payload: int) -> dict:
    """`proposers` threads, each keeping `window` proposals in flight for
    `seconds`; entries/s counts those applied, up to the last callback."""
    done = threading.Condition()
    state = {"ok": 0, "failed": 0, "outstanding": 0}
    end = time.perf_counter() + seconds

    def callback(result, error) -> None:
        with done:
            state["outstanding"] -= 1
            state["ok" if error == FAIL_REASON.SUCCESS else "failed"] += 1
            done.notify_all()

    def proposer() -> None:
        mine = threading.BoundedSemaphore(window)

        def cb(result, error) -> None:
            mine.release()
            callback(result, error)

        while time.perf_counter() < end:
            if not mine.acquire(timeout=0.5):
                continue
            with done:
                state["outstanding"] += 1
            obj.put(os.urandom(payload), callback=cb)

    began = time.perf_counter()
    threads = [threading.Thread(target=proposer, daemon=True) for _ in range(proposers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with done:
        done.wait_for(lambda: state["outstanding"] == 0, timeout=30)
        took = time.perf_counter() - began
        return {"entries_per_s": state["ok"] / took, "committed": state["ok"], "failed": state["failed"],
                "left": state["outstanding"], "seconds": took}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--self", required=True, dest="self_addr")
    p.add_argument("--partners", nargs="*", default=[])
    p.add_argument("--control", type=int, required=True)
    p.add_argument("--no-batch", action="store_true", help="appendEntriesUseBatch=False")
    p.add_argument("--frames", action="store_true", help="drive 10 Hz frames while leading")
    p.add_argument("--min-timeout", type=float, default=0.151)
    p.add_argument("--max-timeout", type=float, default=0.3)
    p.add_argument("--append-period", type=float, default=0.05)
    p.add_argument("--retry", type=float, default=0.5, help="connectionRetryTime (s)")
    p.add_argument("--exit-with-parent", type=int)
    args = p.parse_args()
    conf = SyncObjConf(raftMinTimeout=args.min_timeout, raftMaxTimeout=args.max_timeout,
                       appendEntriesPeriod=args.append_period, appendEntriesUseBatch=not args.no_batch,
                       connectionRetryTime=args.retry, dynamicMembershipChange=False)
    obj = Frames(args.self_addr, args.partners, conf)
    stop = threading.Event()
    if args.frames:
        threading.Thread(target=drive_frames, args=(obj, stop), daemon=True).start()
    if args.exit_with_parent:
        def watch() -> None:
            while os.getppid() == args.exit_with_parent:
                time.sleep(0.25)
            os._exit(0)
        threading.Thread(target=watch, daemon=True).start()

    class Handler(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            for line in self.rfile:
                req = json.loads(line)
                op = req.get("op")
                try:
                    ans = answer(req, op)
                except Exception as exc:  # SyncObjException (timeout, not leader...), bad request
                    ans = {"error": f"{type(exc).__name__}: {exc}"}
                self.wfile.write(json.dumps(ans).encode() + b"\n")
                self.wfile.flush()

    def answer(req: dict, op) -> dict:
        if op == "status":
            leader = obj._getLeader()
            ans = {"leader": obj._isLeader(), "leader_addr": leader.address if leader else None,
                   "term": obj._getTerm(), "frame": obj.frame, "commit": obj.raftCommitIndex,
                   "applied": obj.raftLastApplied, "ready": obj.isReady(), "pid": os.getpid()}
        elif op == "sequential":
            ans = sequential(obj, int(req["count"]), int(req["payload"]))
            s = ans["samples_ms"]
            ans["p50"] = statistics.median(s) if s else None
        elif op == "throughput":
            ans = throughput(obj, float(req["seconds"]), int(req["proposers"]), int(req["window"]),
                             int(req["payload"]))
        else:
            ans = {"error": f"unknown op {op!r}"}
        return ans

    class Server(socketserver.ThreadingTCPServer):
        allow_reuse_address = True
        daemon_threads = True

    with Server(("127.0.0.1", args.control), Handler) as server:
        server.serve_forever()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
