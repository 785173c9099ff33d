#!/usr/bin/env python3
"""How true the failure table is, and how fast a kill gets its row.

    python scripts/bench_failure_rows.py [--agents 30] [--voters 5] [--learners 3]
                                         [--healthy [--frames 150]]
                                         [--code DIR] [--json FILE] [--keep DIR]

Kills (the default): N agent processes, V of them voters, on free loopback
ports (cluster/testbed/processes.py: the nodes alone, no supervisor).  Once
the leader has heard every node (its progress shows each) and 20 more
frames are committed, it SIGKILLs --learners learners one after the other,
then a follower voter, then the leader, each once the one before has its
row, and times each from the kill to the first `failure` row of that node
in the leader's events.csv (polled every 20 ms; both stamps come from
time.time() on one machine).  It then tells the last leader that the run
ends, as the supervisor does, and stops every process.

--healthy: one `rafting-cluster run` of a scenario with no fault, --frames
long (the supervisor, as a user runs it): every `failure` row is false.

Either run's merged timeline is then held against its faults
(cluster/record/failures.py), and printed:

  kill -> row   for each kill, the delay, and who wrote the row;
  unexplained   `failure` rows of nodes nothing happened to, split into
                those before the first committed frame (start-up), while
                framing, and after the run's last frame (its end);
  raw rows      `failure` rows in the nodes' own files, before the merge
                drops the repeats;
  handshakes    from the nodes' logs: connections a node refused (their
                handshake failed: "refused connection from"), and the
                accepted connections its listener timed out before their
                handshake (its last "since start ... timed out N") -- the
                start-up storm of issue 22 item 2.

The nodes run the code in --code (a checkout: their PYTHONPATH), by default
this script's own, while this one's harness and cluster/record read the
result: so one script measures the code before and after a change
(`--code ../main`).  Every process is stopped by pid at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import ROOT, command_line, exit_with, interruptible, machine, stop_pids, write_json
from cluster.ports import free_base_port
from cluster.record.failures import judge
from cluster.record.run import Run
from cluster.rundir import RunDir
from cluster.testbed.processes import Cluster

HOST = "127.0.0.1"
TIMED_OUT = re.compile(r"since start [^;]*?timed out (\d+)")  # rafting/net/listener.py's words
WAIT_S = 180.0  # deadline of each step (a loaded machine)
POLL_S = 0.02


# --- the runs ---------------------------------------------------------------------------


def kill_run(work: Path, agents: int, voters: int, learners: int) -> tuple[Path, list[dict]]:
    """The kills (module docstring); returns the run directory and each kill's row as the leader saw it."""
    timed = []
    with Cluster(work / "run", agents, cluster={"voters": voters}) as c:
        c.start()
        leader = c.wait_leader(timeout=WAIT_S)

        leader = c.wait_heard_by_leader(agents, timeout=WAIT_S)
        frame = c.status(leader)["frame"]
        c.wait_until(lambda: c.status(leader)["frame"] >= frame + 20, "20 frames more", timeout=WAIT_S)
        victims = [("learner", n) for n in range(agents - 1, agents - 1 - learners, -1) if n >= voters]
        victims.append(("voter", min(v for v in range(voters) if v != leader)))
        victims.append(("leader", leader))
        for what, victim in victims:
            writer = leader
            began = time.time()
            c.kill(victim)
            if what == "leader":
                writer = c.wait_leader(ids=[v for v in range(voters) if c.running(v)], timeout=WAIT_S)
            row = c.wait_until(lambda: first_failure(c, writer, victim, began), f"node {victim}'s row", WAIT_S)
            timed.append({"what": what, "node": victim, "by": writer, "delay_ms": 1000 * (row[0] - began),
                          "row": row[1]})
            leader = writer
        c.request(leader, {"op": "ending"})  # as the supervisor does before it stops the followers
    return work / "run", timed


def first_failure(c: Cluster, writer: int, node: int, since: float) -> tuple[float, str] | None:
    for r in c.rows(writer, "events.csv"):
        if r["type"] == "failure" and r["node"] == str(node) and float(r["wall_time"]) >= since:
            return float(r["wall_time"]), r["detail"]
    return None


def healthy_run(work: Path, agents: int, voters: int, frames: int, code: Path) -> tuple[Path, int | None]:
    """One `rafting-cluster run` of a scenario with no fault; returns the run directory and its exit status."""
    path = work / "healthy.toml"
    path.write_text(f'[scenario]\nname = "healthy"\nframes = {frames}\n\n[cluster]\nagents = {agents}\n'
                    f"voters = {voters}\nbase_port = {free_base_port(HOST, agents + 2)}\n")
    run_dir = work / "run"
    up = subprocess.Popen([sys.executable, "-m", "cluster.cli", "run", str(path), "--run-dir", str(run_dir),
                           "--quiet", "--timeout", str(WAIT_S * 3)], stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, cwd=code)
    try:
        up.wait(WAIT_S * 4)
    finally:
        stop_pids(node_pids(run_dir), procs=[up], marker=str(run_dir))
    return run_dir, up.returncode


# --- reading ----------------------------------------------------------------------------


def measure(run_dir: Path) -> dict:
    run = Run.of(RunDir(run_dir))
    events = run.events
    table = judge(events)
    first = min((e.wall_time for e in events if e.type == "first-frame"), default=None)
    if first is None:  # code that writes no first-frame rows: the first row at frame 1 or later bounds it
        first = min((e.wall_time for e in events if (e.frame or 0) >= 1), default=None)
    top = max((e.frame for e in events if e.frame is not None), default=None)
    last = min((e.wall_time for e in events if e.frame == top), default=None)

    def phase(t: float) -> str:
        if first is None or t < first:
            return "start-up"
        return "end" if last is not None and t >= last else "framing"

    unexplained: dict[str, int] = {"start-up": 0, "framing": 0, "end": 0}
    for e in table.unexplained:
        unexplained[phase(e.wall_time)] += 1
    refused, timed_out = handshake_losses(run_dir)
    return {"unexplained": unexplained, "unexplained_total": len(table.unexplained),
            "unexplained_rows": [(e.node, e.frame, e.detail) for e in table.unexplained][:50],
            "undetected_kills": [d.fault.node for d in table.detections
                                 if d.fault.type == "simulate failure" and d.row is None],
            "failure_rows_merged": sum(1 for e in events if e.type == "failure"),
            "failure_rows_raw": sum(1 for evs in run.node_events.values() for e in evs if e.type == "failure"),
            "handshake_refusals": refused, "handshake_timeouts": timed_out}


def handshake_losses(run_dir: Path) -> tuple[int, int]:
    """(connections refused, accepted connections timed out before their handshake), over every node's log."""
    refused = timed_out = 0
    for log in (run_dir / "nodes").glob("*/node.log"):
        last = 0
        for line in log.read_text(errors="replace").splitlines():
            if "refused connection from" in line:
                refused += 1
            elif (m := TIMED_OUT.search(line)) is not None:
                last = int(m.group(1))
        timed_out += last
    return refused, timed_out


def node_pids(run_dir: Path) -> list[int]:
    out = []
    for pid_file in (run_dir / "nodes").glob("*/pid"):
        with contextlib.suppress(OSError, ValueError):
            out.append(int(pid_file.read_text().strip()))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=30)
    parser.add_argument("--voters", type=int, default=5)
    parser.add_argument("--learners", type=int, default=3, help="learners killed, one after the other")
    parser.add_argument("--healthy", action="store_true", help="a run with no fault (`rafting-cluster run`)")
    parser.add_argument("--frames", type=int, default=150, help="--healthy: the run's frames")
    parser.add_argument("--code", type=Path, default=ROOT, help="the checkout the nodes run (default: this one)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the run directory in DIR")
    args = parser.parse_args(argv)
    interruptible()
    code = args.code.resolve()
    os.environ["PYTHONPATH"] = str(code)  # what the nodes (and `run`) import ...
    args.json = args.json.resolve() if args.json else None
    args.keep = args.keep.resolve() if args.keep else None
    os.chdir(code)  # ... and `python -m` puts the working directory first on their path
    cmdline = command_line(argv)
    print(f"command: {cmdline}", flush=True)
    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-fail-")
    began = time.monotonic()
    with keep as tmp:
        work = Path(tmp).resolve()
        work.mkdir(parents=True, exist_ok=True)
        status, kills = None, []
        if args.healthy:
            run_dir, status = healthy_run(work, args.agents, args.voters, args.frames, code)
        else:
            run_dir, kills = kill_run(work, args.agents, args.voters, args.learners)
        result = measure(run_dir) | {
            "command": cmdline, "mode": "healthy" if args.healthy else "kills", "kills": kills,
            "run_status": status, "wall_s": time.monotonic() - began, "agents": args.agents,
            "voters": args.voters, "code": str(code), "machine": machine()}
    for k in kills:
        print(f"  kill of {k['what']} {k['node']} -> failure row: {k['delay_ms']:.0f} ms (by node {k['by']}: "
              f"{k['row']})")
    u = result["unexplained"]
    print(f"  unexplained failure rows: {result['unexplained_total']} (start-up {u['start-up']}, framing "
          f"{u['framing']}, end {u['end']}); kills without a row: {result['undetected_kills']}; failure rows "
          f"merged {result['failure_rows_merged']}, in the nodes' files {result['failure_rows_raw']}")
    print(f"  handshakes: {result['handshake_refusals']} connection(s) refused, {result['handshake_timeouts']} "
          "timed out before their handshake")
    print(f"  run exit status {status}; load average {result['machine']['loadavg']}", flush=True)
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    exit_with(main)
