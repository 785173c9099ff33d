#!/usr/bin/env python3
"""How true the failure table is, and how fast a kill gets its row.

    python scripts/bench_failure_rows.py [--agents 30] [--voters 5] [--frames 90]
                                         [--kill 5@30 follower@50 leader@70 | --healthy]
                                         [--code DIR] [--json FILE] [--keep DIR]

One real run (`rafting-cluster run` of a scenario this script writes, on
free loopback ports): N agents, V of them voters, SIGKILLs at the given
frames (NODE@FRAME; NODE an id or a scenario word: leader, follower, ...).
Its merged timeline is then held against its faults
(cluster/record/failures.py), and printed:

  kill -> row   for each kill, the time from the supervisor's `simulate
                failure` row to the first `failure` row of that node (both
                wall-clock stamps of one machine), and who wrote it;
  unexplained   `failure` rows of nodes nothing happened to, split into
                those before the first committed frame (start-up), while
                framing, and after the run's last frame (its end);
  raw rows      `failure` rows in the nodes' own files, before the merge
                drops the repeats.

The cluster runs the code in --code (a checkout: its PYTHONPATH), by
default this script's own, while the timeline is read with this one's
cluster/record: so one script measures the code before and after a change
(`--code ../main`).  The
run's own checks are reported (its exit status), not required.  Every
process is stopped by pid at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import ROOT, command_line, interruptible, machine, stop_pids, write_json
from cluster.ports import free_base_port
from cluster.record.failures import judge
from cluster.record.run import Run
from cluster.rundir import RunDir

HOST = "127.0.0.1"


def scenario(agents: int, voters: int, frames: int, port: int, kills: list[tuple[str, int]]) -> str:
    out = ["[scenario]", 'name = "failure-rows"', f"frames = {frames}", "", "[cluster]", f"agents = {agents}",
           f"voters = {voters}", f"base_port = {port}", ""]
    for node, frame in kills:
        target = node if not node.isdigit() else int(node)
        out += ["[[action]]", f"frame = {frame}", 'do = "kill"', f"node = {target!r}".replace("'", '"'), ""]
    return "\n".join(out)


def parse_kill(text: str) -> tuple[str, int]:
    node, _, frame = text.partition("@")
    if not node or not frame.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: expected NODE@FRAME (5@30, leader@70)")
    return node, int(frame)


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
    raw = sum(1 for evs in run.node_events.values() for e in evs if e.type == "failure")
    kills = [{"node": d.fault.node, "frame": d.fault.frame, "detail": d.fault.detail,
              "delay_ms": None if d.delay_s is None else 1000 * d.delay_s,
              "row": None if d.row is None else d.row.detail,
              "by": None if d.row is None else d.row.source}
             for d in table.detections if d.fault.type == "simulate failure"]
    return {"kills": kills, "unexplained": unexplained, "unexplained_total": len(table.unexplained),
            "unexplained_rows": [(e.node, e.frame, e.detail) for e in table.unexplained][:50],
            "failure_rows_merged": sum(1 for e in events if e.type == "failure"), "failure_rows_raw": raw}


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
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--kill", type=parse_kill, nargs="*", metavar="NODE@FRAME",
                        default=[("5", 30), ("follower", 50), ("leader", 70)])
    parser.add_argument("--healthy", action="store_true", help="no kills: every failure row is unexplained")
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--code", type=Path, default=ROOT, help="the checkout whose cluster runs (default: this one)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the run directory in DIR")
    args = parser.parse_args(argv)
    interruptible()
    kills = [] if args.healthy else args.kill
    cmdline = command_line(argv)
    print(f"command: {cmdline}", flush=True)
    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-fail-")
    with keep as tmp:
        work = Path(tmp).resolve()
        work.mkdir(parents=True, exist_ok=True)
        path = work / "failure-rows.toml"
        path.write_text(scenario(args.agents, args.voters, args.frames, free_base_port(HOST, args.agents + 2),
                                 kills))
        run_dir = work / "run"
        env = dict(os.environ, PYTHONPATH=str(args.code.resolve()))
        began = time.monotonic()
        up = subprocess.Popen([sys.executable, "-m", "cluster.cli", "run", str(path), "--run-dir", str(run_dir),
                               "--quiet", "--timeout", str(args.timeout)], stdin=subprocess.DEVNULL, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                              cwd=args.code)
        try:
            out, _ = up.communicate(timeout=args.timeout + 60)
        finally:
            stop_pids(node_pids(run_dir), procs=[up], marker=str(run_dir))
        result = measure(run_dir) | {"command": cmdline, "run_status": up.returncode,
                                     "run_tail": out.strip().splitlines()[-3:], "wall_s": time.monotonic() - began,
                                     "agents": args.agents, "voters": args.voters, "frames": args.frames,
                                     "code": str(args.code.resolve()),
                                     "machine": machine()}
    for k in result["kills"]:
        delay = "never" if k["delay_ms"] is None else f"{k['delay_ms']:.0f} ms"
        print(f"  kill of node {k['node']} at frame {k['frame']} -> failure row: {delay}"
              + (f" (by node {k['by']}: {k['row']})" if k["row"] else ""))
    u = result["unexplained"]
    print(f"  unexplained failure rows: {result['unexplained_total']} (start-up {u['start-up']}, framing "
          f"{u['framing']}, end {u['end']}); failure rows merged {result['failure_rows_merged']}, "
          f"in the nodes' files {result['failure_rows_raw']}")
    print(f"  run exit status {result['run_status']}; load average {result['machine']['loadavg']}")
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
