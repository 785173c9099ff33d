#!/usr/bin/env python3
"""The peer: PySyncObj 0.3.17, five processes on loopback, measured the way
scripts/bench_restart.py and scripts/bench_commit.py measure our cluster.

    python scripts/bench_pysyncobj.py [--trials 30] [--signals KILL STOP] [--count 500]
                                      [--seconds 10] [--proposers 4] [--window 64]
                                      [--payload 100] [--poll-ms 2] [--json FILE]

Timing: raftMinTimeout 0.151, raftMaxTimeout 0.3, appendEntriesPeriod 0.05
(our heartbeat 50 ms, election timeout 150-300 ms); connectionRetryTime 0.5 s
(default 5 s) so that a restarted node is reconnected quickly between trials.

failover     the nodes drive 10 Hz frames as our agents do (pysyncobj_node.py);
             SIGKILL (or SIGSTOP) the leader and poll the survivors every
             --poll-ms until one reports a leader in a later term and until one
             has applied a frame past the last frame at the kill (the next
             committed entry).  A killed node is started again, a stopped one
             continued, and all caught up before the next trial.
sequential   --count proposals one after another (sync=True: answered once
             applied in the leader), made inside the leader's process, with and
             without PySyncObj's batching (appendEntriesUseBatch).
throughput   --proposers threads inside the leader, each keeping --window
             proposals in flight for --seconds; committed entries/s up to the
             last callback, with and without batching.

PySyncObj keeps its log in memory and never fsyncs.  Every process is stopped
by pid at the end, also on Ctrl-C (and each node exits with this process).
"""

from __future__ import annotations

import argparse
import os
import json
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from cluster.ports import free_base_port
from benchlib import (
    command_line, exit_with, interruptible, machine, package_versions, percentile, spread, spread_line, stop_pids,
    write_json,
)

HOST = "127.0.0.1"
NODE = Path(__file__).resolve().parent / "pysyncobj_node.py"
NODES = 5


class Unavailable(Exception):
    """The node does not answer (killed, stopped, still starting)."""


class Control:
    """A kept-open line-JSON connection to one node's control port."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = None
        self.file = None

    def request(self, req: dict, timeout: float = 0.5) -> dict:
        try:
            if self.sock is None:
                self.sock = socket.create_connection((HOST, self.port), timeout=timeout)
                self.file = self.sock.makefile("rb")
            self.sock.settimeout(timeout)
            self.sock.sendall(json.dumps(req).encode() + b"\n")
            line = self.file.readline()
            if not line:
                raise OSError("closed")
            return json.loads(line)
        except (OSError, ValueError) as exc:
            self.close()
            raise Unavailable(str(exc)) from None

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.file.close()
                self.sock.close()
            except OSError:
                pass
        self.sock = self.file = None


class PeerCluster:
    def __init__(self, batch: bool, frames: bool) -> None:
        base = free_base_port(HOST, 2 * NODES)
        self.raft_ports = [base + i for i in range(NODES)]
        self.control_ports = [base + NODES + i for i in range(NODES)]
        self.batch, self.frames = batch, frames
        self.procs: dict[int, subprocess.Popen] = {}
        self.all: list[subprocess.Popen] = []
        self.controls = {i: Control(p) for i, p in enumerate(self.control_ports)}

    def address(self, i: int) -> str:
        return f"{HOST}:{self.raft_ports[i]}"

    def start_node(self, i: int) -> None:
        cmd = [sys.executable, str(NODE), "--self", self.address(i),
               "--partners", *[self.address(j) for j in range(NODES) if j != i],
               "--control", str(self.control_ports[i]), "--exit-with-parent", str(os.getpid())]
        cmd += [] if self.batch else ["--no-batch"]
        cmd += ["--frames"] if self.frames else []
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        self.procs[i] = proc
        self.all.append(proc)

    def start(self) -> "PeerCluster":
        for i in range(NODES):
            self.start_node(i)
        return self

    def stop(self) -> list[int]:
        for c in self.controls.values():
            c.close()
        return stop_pids(procs=self.all)

    def __enter__(self) -> "PeerCluster":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def status(self, i: int, timeout: float = 0.5) -> dict | None:
        try:
            return self.controls[i].request({"op": "status"}, timeout)
        except Unavailable:
            return None

    def statuses(self, ids=None) -> dict[int, dict]:
        out = {}
        for i in (range(NODES) if ids is None else ids):
            s = self.status(i)
            if s is not None:
                out[i] = s
        return out

    def leader(self, ids=None) -> tuple[int | None, dict]:
        st = self.statuses(ids)
        leaders = [i for i, s in st.items() if s["leader"]]
        return (max(leaders, key=lambda i: st[i]["term"]) if leaders else None), st

    def wait(self, predicate, what: str, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = predicate()
            if got:
                return got
            time.sleep(0.02)
        raise TimeoutError(f"PySyncObj: timed out after {timeout:g} s waiting for {what}")

    def caught_up(self) -> int | None:
        """The leader's id, once all five follow it and have applied its commit (within 2)."""
        leader, st = self.leader()
        if leader is None or len(st) < NODES:
            return None
        top = st[leader]
        ok = all(s["ready"] and s["leader_addr"] == self.address(leader) and s["applied"] >= top["commit"] - 2
                 for s in st.values())
        if self.frames:
            ok = ok and top["frame"] >= 2
        return (leader,) if ok else None

    def wait_caught_up(self, timeout: float = 30.0) -> int:
        return self.wait(self.caught_up, "every node to follow one leader and catch up", timeout)[0]


def failover_trial(c: PeerCluster, sig: int, poll: float, timeout: float = 10.0) -> dict:
    leader = c.wait_caught_up()
    st = c.status(leader)
    survivors = [i for i in range(NODES) if i != leader]
    c.controls[leader].close()
    began = time.monotonic()
    c.procs[leader].send_signal(sig)
    t_leader = t_frame = None
    frame = None
    while (t_leader is None or t_frame is None) and time.monotonic() - began < timeout:
        answers = c.statuses(survivors)
        now = time.monotonic() - began
        if frame is None:  # a frame the old leader committed in its last moments is not the next one
            frame = max([st["frame"]] + [s["frame"] for s in answers.values()])
        for s in answers.values():
            if t_leader is None and s["leader"] and s["term"] > st["term"]:
                t_leader = now
            if t_frame is None and s["frame"] > frame:
                t_frame = now
        time.sleep(poll)
    if sig == signal.SIGKILL:
        c.procs[leader].wait(5)
        c.start_node(leader)
    else:
        c.procs[leader].send_signal(signal.SIGCONT)
    return {"killed": leader, "leader_polled": t_leader and t_leader * 1000, "frame": t_frame and t_frame * 1000}


def failover(trials: int, signals: list[str], poll: float) -> dict:
    """`trials` failovers for each signal, one after the other, on one cluster."""
    out = {}
    with PeerCluster(batch=True, frames=True).start() as c:
        c.wait_caught_up(60)
        aborted = None
        for name in signals:
            rounds = []
            try:
                for _ in range(trials):
                    rounds.append(failover_trial(c, getattr(signal, f"SIG{name}"), poll))
            except TimeoutError as exc:  # the cluster did not settle before a trial
                aborted = f"stopped after {len(rounds)} of {trials} rounds: {exc}"
            out[name] = {"signal": name, "trials": rounds, "aborted": aborted,
                         "to_leader_ms": spread([r["leader_polled"] for r in rounds]),
                         "to_next_frame_ms": spread([r["frame"] for r in rounds])}
            if aborted:
                break
        out["final_terms"] = sorted({s["term"] for s in c.statuses().values()})
    return out


def commit(batch: bool, count: int, seconds: float, proposers: int, window: int, payload: int) -> dict:
    with PeerCluster(batch=batch, frames=False).start() as c:
        leader = c.wait_caught_up(60)
        ctl = c.controls[leader]
        seq = ctl.request({"op": "sequential", "count": count, "payload": payload}, timeout=count * 1.0 + 30)
        if "error" in seq:
            raise RuntimeError(f"PySyncObj sequential: {seq['error']}")
        s = seq["samples_ms"]
        thr = ctl.request({"op": "throughput", "seconds": seconds, "proposers": proposers, "window": window,
                           "payload": payload}, timeout=seconds + 60)
        if "error" in thr:
            raise RuntimeError(f"PySyncObj throughput: {thr['error']}")
        kept = c.leader()[0] == leader
    return {"batch": batch, "count": len(s), "p50": statistics.median(s), "p90": percentile(s, 0.9),
            "p99": percentile(s, 0.99), "max": max(s), "throughput": thr, "leader_kept": kept}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=30, help="failovers per signal")
    parser.add_argument("--signals", nargs="*", default=["KILL", "STOP"], choices=["KILL", "STOP"])
    parser.add_argument("--count", type=int, default=500, help="sequential proposals, unbatched")
    parser.add_argument("--batched-count", type=int, default=100,
                        help="sequential proposals with batching (each waits for a 50 ms period)")
    parser.add_argument("--seconds", type=float, default=10.0, help="throughput: proposing time")
    parser.add_argument("--proposers", type=int, default=4, help="throughput: proposer threads")
    parser.add_argument("--window", type=int, default=64, help="throughput: proposals in flight per proposer")
    parser.add_argument("--payload", type=int, default=100, help="bytes per proposal")
    parser.add_argument("--poll-ms", type=float, default=2.0)
    parser.add_argument("--no-commit", action="store_true", help="failover only")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    interruptible()
    cmdline = command_line(argv)
    print(f"command: {cmdline}", flush=True)
    version = package_versions()["pysyncobj"]
    if version is None:
        print("pysyncobj is not installed (pip install -e '.[bench]'); nothing measured", file=sys.stderr)
        write_json(args.json, {"command": cmdline, "skipped": "pysyncobj is not installed"})
        return 3
    print(f"PySyncObj {version}, {NODES} processes on {HOST}, raftMinTimeout 0.151 raftMaxTimeout 0.3 "
          f"appendEntriesPeriod 0.05", flush=True)
    result = {"command": cmdline, "version": version, "machine": machine(), "failover": {}, "commit": {},
              "proposers": args.proposers, "window": args.window, "seconds": args.seconds, "errors": []}
    if args.signals:
        found = failover(args.trials, args.signals, args.poll_ms / 1000)
        result["final_terms"] = found.pop("final_terms")
        result["failover"] = found
        for name, f in found.items():
            print(spread_line(f"SIG{name} leader -> survivor polled as leader",
                              [r["leader_polled"] for r in f["trials"]]))
            print(spread_line(f"SIG{name} leader -> next committed frame", [r["frame"] for r in f["trials"]]))
            if f["aborted"]:
                print(f"  ABORTED: {f['aborted']}")
        print(f"terms at the end: {result['final_terms']} ({len(args.signals) * args.trials} failovers)", flush=True)
        result["errors"] += [f"SIG{k}: {f['aborted']}" for k, f in found.items() if f["aborted"]]
        write_json(args.json, result)
    if not args.no_commit:
        for batch in (False, True):
            n = args.batched_count if batch else args.count
            key = "batched" if batch else "unbatched"
            try:
                r = result["commit"][key] = commit(batch, n, args.seconds, args.proposers, args.window, args.payload)
            except (RuntimeError, TimeoutError, Unavailable) as exc:
                print(f"{key}: FAILED: {exc}", flush=True)
                result["errors"].append(f"{key}: {exc}")
                continue
            t = r["throughput"]
            print(f"{'batched' if batch else 'unbatched':<10} sequential p50 {r['p50']:7.2f} p90 {r['p90']:7.2f} "
                  f"p99 {r['p99']:7.2f} ms (n={r['count']});  throughput {t['entries_per_s']:9,.0f} entries/s "
                  f"({args.proposers} x {args.window} in flight, {t['seconds']:.1f} s, {t['failed']} failed)",
                  flush=True)
    write_json(args.json, result)
    return 1 if result["errors"] else 0


if __name__ == "__main__":
    exit_with(main)
