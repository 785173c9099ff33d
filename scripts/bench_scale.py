#!/usr/bin/env python3
"""How the swarm holds up as it grows: one real cluster per size.

    python scripts/bench_scale.py [--agents-list 5 25 50 100 150 200] [--frames 300]
                                  [--voters 5] [--timeout S] [--stall S]
                                  [--json FILE] [--table FILE] [--plot FILE] [--keep DIR]

For each size N: `rafting-cluster up --agents N --frames F [--voters V]` in
its own run directory, on free loopback ports (cluster.ports.free_base_port),
and while it runs this script samples, without talking to any node:

  frames      node 0's positions.csv, stat'ed every 5 ms: the time each new
              frame first shows there.  frames/s is (last - first frame) /
              (their times) -- the framing rate, start-up excluded, as
              summary.json's frames_per_second (first committed frame to
              the last, from the nodes' own rows: `frames_per_s_summary`
              beside it); the frame interval percentiles are the gaps
              between frames (resolution ~5 ms);
  start-up    from the Popen of `up` to node 0's first committed frame
              (the init entry, frame 0) in its positions.csv, and to the
              first `leader` row of events.csv;
  CPU, RSS    /proc/<pid>/stat and /proc/<pid>/status of every node pid
              (nodes/<id>/pid) every 0.5 s: CPU % of one core over each
              node's life, VmRSS per sample (mean) and VmHWM (peak).

  by role     from the same samples, between the first frame seen and the
              last before the end: CPU ms per frame of the busiest voter
              (the leader) and the median learner's.

The rest comes from what the run directory records once `up` has finished
(summary.json, written by cluster/record/summary.py): elections, candidate
events, commit latency p50/p99 (propose -> applied at the leader), frames
reached, its startup_s (from the supervisor's `up` row, not from the Popen),
and the `failure` rows of the merged events.csv -- with no fault injected,
every one of them is false (issue 22) -- and, from each node's last
status.json, its connections: handshakes (connections made) and refused.
Once summary.json is there `up` is stopped before it draws the run's figures
(they take longer than the run at 3 agents), unless --figures.

`--voters` is passed only when `up --help` lists it; otherwise every agent is a
voter, and the output says so.  A size that does not finish within its
timeout, or commits no new frame for --stall seconds, is stopped (SIGTERM to
`up`, which stops its nodes and writes its summary) and reported as
collapsed.  Every process is stopped by pid at the end, also on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cluster.ports import free_base_port
from scale_sampling import FrameWatch, ProcSample, node_pids, sample_proc
from benchlib import command_line, exit_with, interruptible, machine, percentile, stop_pids, write_json

HOST = "127.0.0.1"
FRAME_POLL_S = 0.005
PROC_POLL_S = 0.5
FINISH_S = 180.0  # s from the last frame for `up` to merge the files, summarize and draw
DEFAULT_SIZES = [5, 25, 50, 100, 150, 200]


def voters_supported() -> bool:
    """Does this checkout's `up` take --voters?  (Probed once.)"""
    out = subprocess.run([sys.executable, "-m", "cluster.cli", "up", "--help"], capture_output=True, text=True,
                         timeout=60)
    return "--voters" in out.stdout


def voters_for(agents: int, wanted: int) -> int:
    v = min(wanted, agents)
    return v if v % 2 else max(1, v - 1)


# --- one size ------------------------------------------------------------------------


def run_size(agents: int, frames: int, voters: int | None, workdir: Path, timeout: float, stall: float,
             started: list[int], figures: bool = False) -> dict:
    base = free_base_port(HOST, agents)
    run_dir = workdir / f"agents-{agents}"
    cmd = [sys.executable, "-m", "cluster.cli", "up", "--agents", str(agents), "--frames", str(frames),
           "--base-port", str(base), "--run-dir", str(run_dir), "--quiet"]
    if voters is not None:
        cmd += ["--voters", str(voters)]
    log_path = workdir / f"up-{agents}.log"
    watch = FrameWatch(run_dir / "nodes" / "0" / "positions.csv")
    procs: dict[int, ProcSample] = {}
    pids: dict[int, int] = {}
    sup = ProcSample()
    window: list[tuple[int, dict[int, float]]] = []  # (frame, CPU seconds of each node) while framing
    outcome = "finished"
    began_wall = time.time()
    with open(log_path, "wb") as log:
        began = time.monotonic()
        up = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                              start_new_session=True)
    started.append(up.pid)
    try:
        next_proc = 0.0
        reached_at = None  # when node 0 showed the last frame; `up` then writes its report
        while up.poll() is None:
            now = time.monotonic()
            watch.poll(now)
            if now >= next_proc:
                next_proc = now + PROC_POLL_S
                for node, pid in node_pids(run_dir).items():
                    if pids.get(node) != pid:
                        pids[node] = pid
                        started.append(pid)
                        procs[pid] = ProcSample()
                    sample_proc(pid, procs[pid])
                sample_proc(up.pid, sup)
                if watch.seen and (watch.last_frame or 0) < frames:  # the framing window: CPU per frame by role
                    window.append((watch.last_frame, {n: procs[pid].cpu_s for n, pid in pids.items()}))
            if reached_at is None and (watch.last_frame or 0) >= frames:
                reached_at = now
            last_progress = watch.seen[-1][0] if watch.seen else began
            if reached_at is None and now - began > timeout:
                outcome = f"collapsed: not done after {timeout:.0f} s"
            elif reached_at is None and watch.seen and now - last_progress > stall:
                outcome = f"collapsed: no new frame for {stall:.0f} s"
            elif reached_at is not None and now - reached_at > FINISH_S:
                outcome = f"finished, but `up` had not written its report {FINISH_S:.0f} s later"
            if outcome != "finished":
                signal_up(up)
                break
            if not figures and reached_at is not None and (run_dir / "summary.json").exists():
                signal_up(up)  # the report is written (atomically); its figures are not needed here
                break
            time.sleep(FRAME_POLL_S)
        try:
            up.wait(60)  # it stops its nodes and writes summary.json
        except subprocess.TimeoutExpired:
            outcome += "; `up` did not stop within 60 s of SIGTERM"
    finally:
        stop_pids(list(pids.values()), procs=[up], marker=str(run_dir))
    wall = time.monotonic() - began
    watch.poll(time.monotonic())
    row = describe(agents, voters, frames, outcome, run_dir, watch, procs, sup, began, began_wall, wall, cmd,
                   up.returncode)
    return row | cpu_per_frame(window, voters if voters is not None else agents) | connections(run_dir)


def cpu_per_frame(window: list[tuple[int, dict[int, float]]], voters: int) -> dict:
    """CPU ms per frame while framing (first sample with a frame to the last
    before the end), of the busiest voter (the leader) and the learners'
    median: at scale, the learners' figure decides how many agents these
    cores hold."""
    if len(window) < 2 or window[-1][0] <= window[0][0]:
        return {"leader_cpu_ms_per_frame": None, "learner_cpu_ms_per_frame": None}
    (f0, c0), (f1, c1) = window[0], window[-1]
    per = {n: 1000 * (c1[n] - c0[n]) / (f1 - f0) for n in c1 if n in c0}
    learners = sorted(v for n, v in per.items() if n >= voters)
    return {"leader_cpu_ms_per_frame": max((v for n, v in per.items() if n < voters), default=None),
            "learner_cpu_ms_per_frame": learners[len(learners) // 2] if learners else None}


def connections(run_dir: Path) -> dict:
    """Connections over the run, summed over every node's last status
    (status.json): dialled, made (each a handshake) and refused."""
    total = {"dials": 0, "connects": 0, "refused": 0}
    for path in (run_dir / "nodes").glob("*/status.json"):
        counts = (read_json(path) or {}).get("connections") or {}
        for key in total:
            total[key] += counts.get(key, 0)
    return {"connections": total}


def signal_up(up: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(up.pid, signal.SIGTERM)


def describe(agents, voters, frames, outcome, run_dir, watch, procs, sup, began, began_wall, wall, cmd,
             returncode) -> dict:
    summary = read_json(run_dir / "summary.json") or {}
    latency = summary.get("commit_latency_ms") or {}
    first_leader = None
    events = run_dir / "events.csv"
    if events.is_file():
        from rafting.records import read_events

        times = [e.wall_time for e in read_events(events) if e.type == "leader"]
        first_leader = min(times) - began_wall if times else None
    seen = watch.seen
    fps = None
    if len(seen) >= 2 and seen[-1][0] > seen[0][0]:
        fps = (seen[-1][1] - seen[0][1]) / (seen[-1][0] - seen[0][0])
    gaps = watch.intervals_ms()
    cpu = [100 * p.cpu_s / p.life_s for p in procs.values() if p.life_s]
    rss = [statistics.mean(p.rss_kib) / 1024 for p in procs.values() if p.rss_kib]
    hwm = [p.hwm_kib / 1024 for p in procs.values() if p.hwm_kib]
    counts = summary.get("event_counts") or {}
    reached = summary.get("last_frame", summary.get("frames"))  # summary's "frames" is a count
    if reached is None and seen:
        reached = seen[-1][1]
    if outcome == "finished" and (reached or 0) < frames:
        outcome = f"collapsed: `up` exited with status {returncode} at frame {reached}"
    return {
        "agents": agents, "voters": voters if voters is not None else agents,
        "voters_setting": voters is not None, "frames_asked": frames, "frames": reached, "outcome": outcome,
        "collapsed": (reached or 0) < frames, "command": " ".join(cmd[1:]).replace(str(run_dir), "RUN"),
        "frames_per_s": fps, "frames_per_s_summary": summary.get("frames_per_second"),
        "interval_p50_ms": statistics.median(gaps) if gaps else None,
        "interval_p99_ms": percentile(gaps, 0.99) if gaps else None,
        "commit_p50_ms": latency.get("p50"), "commit_p99_ms": latency.get("p99"),
        "elections": summary.get("elections"), "candidate_events": counts.get("candidate", 0) if summary else None,
        "two_leaders_terms": summary.get("terms_with_two_leaders"),
        "startup_to_first_frame_s": seen[0][0] - began if seen else None,
        "startup_s_summary": summary.get("startup_s"),
        "failure_rows": counts.get("failure", 0) if summary else None,
        "startup_to_leader_s": first_leader,
        "cpu_pct_mean": statistics.mean(cpu) if cpu else None, "cpu_pct_max": max(cpu) if cpu else None,
        "rss_mib_mean": statistics.mean(rss) if rss else None, "rss_mib_max": max(hwm) if hwm else None,
        "supervisor_cpu_pct": 100 * sup.cpu_s / sup.life_s if sup.life_s else None,
        "nodes_sampled": len(procs), "wall_s": wall,
    }


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# --- output ------------------------------------------------------------------------


def fmt(value, spec: str = ".1f", none: str = "–") -> str:
    return none if value is None else format(value, spec)


def table(rows: list[dict]) -> str:
    head = ("| agents | voters | frames | frames/s | interval p50 / p99 ms | commit p50 / p99 ms | elections "
            "| candidate events | start-up s (frame 0 / leader) | CPU % per node mean / max "
            "| RSS MiB per node mean / peak | CPU ms per frame leader / learner | handshakes / refused "
            "| failure rows | outcome |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        out.append(f"| {r['agents']} | {r['voters']}{'' if r['voters_setting'] else ' (all)'} "
                   f"| {fmt(r['frames'], 'd')} / {r['frames_asked']} | {fmt(r['frames_per_s'], '.2f')} "
                   f"| {fmt(r['interval_p50_ms'])} / {fmt(r['interval_p99_ms'])} "
                   f"| {fmt(r['commit_p50_ms'], '.2f')} / {fmt(r['commit_p99_ms'], '.2f')} "
                   f"| {fmt(r['elections'], 'd')} | {fmt(r['candidate_events'], 'd')} "
                   f"| {fmt(r['startup_to_first_frame_s'])} / {fmt(r['startup_to_leader_s'])} "
                   f"| {fmt(r['cpu_pct_mean'])} / {fmt(r['cpu_pct_max'])} "
                   f"| {fmt(r['rss_mib_mean'])} / {fmt(r['rss_mib_max'])} "
                   f"| {fmt(r.get('leader_cpu_ms_per_frame'))} / {fmt(r.get('learner_cpu_ms_per_frame'), '.2f')} "
                   f"| {fmt(r.get('connections', {}).get('connects'), 'd')} / "
                   f"{fmt(r.get('connections', {}).get('refused'), 'd')} | {fmt(r.get('failure_rows'), 'd')} "
                   f"| {r['outcome']} |")
    return "\n".join(out) + "\n"


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    xs = [r["agents"] for r in rows]
    fps = [r["frames_per_s"] if r["frames_per_s"] is not None else 0.0 for r in rows]
    a.plot(xs, fps, "o-", label="frames/s (start-up excluded)")
    for r, y in zip(rows, fps):
        if r["collapsed"]:
            a.plot([r["agents"]], [y], "rx", markersize=12)
    a.axhline(10, color="grey", lw=0.8, ls=":", label="10 Hz (one frame per dt)")
    a.axhline(9.5, color="green", lw=0.8, ls="--", label="target 9.5 frames/s at 100 agents")
    a.set_xlabel("agents")
    a.set_ylabel("frames/s")
    a.set_ylim(bottom=0)
    a.legend(fontsize=8, loc="lower left")
    a.set_title("frame rate (red x: collapsed)")
    for key, style in (("commit_p50_ms", "o-"), ("commit_p99_ms", "s--")):
        pts = [(r["agents"], r[key]) for r in rows if r[key]]
        if pts:
            b.plot(*zip(*pts), style, label=key.replace("commit_", "commit ").replace("_ms", ""))
    b.axhline(5, color="green", lw=0.8, ls="--", label="target p50 5 ms at 100 agents")
    b.set_yscale("log")
    b.set_xlabel("agents")
    b.set_ylabel("commit latency, ms (log)")
    b.legend(fontsize=8)
    b.set_title("commit latency (propose -> applied at the leader)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents-list", type=int, nargs="+", default=DEFAULT_SIZES, metavar="N")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--voters", type=int, default=5, help="voters when `up` has the setting (default 5)")
    parser.add_argument("--timeout", type=float, help="seconds per size (default: 30 + 2 x the 10 Hz time)")
    parser.add_argument("--stall", type=float, default=20.0, help="collapsed after this long without a new frame")
    parser.add_argument("--json", type=Path, help="write the rows and the machine here")
    parser.add_argument("--table", type=Path, help="write the markdown table here")
    parser.add_argument("--plot", type=Path, help="write the PNG plot here")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the run directories in DIR")
    parser.add_argument("--figures", action="store_true",
                        help="let each `up` draw its run's figures (by default it is stopped once summary.json "
                             "is written)")
    args = parser.parse_args(argv)
    interruptible()
    timeout = args.timeout or 30 + 2 * args.frames / 10
    cmdline = command_line(argv)
    print(f"command: {cmdline}", flush=True)
    has_voters = voters_supported()
    note = (f"`up --voters` is available: {args.voters} voters, the other agents learners" if has_voters else
            "`up` has no --voters setting in this checkout: every agent is a voter")
    print(note, flush=True)
    rows: list[dict] = []
    started: list[int] = []
    workdir = None
    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-scale-")
    try:
        with keep as tmp:
            workdir = Path(tmp).resolve()
            workdir.mkdir(parents=True, exist_ok=True)
            for n in args.agents_list:
                voters = voters_for(n, args.voters) if has_voters else None
                print(f"{n} agents ({voters or n} voters), {args.frames} frames ...", flush=True)
                row = run_size(n, args.frames, voters, workdir, timeout, args.stall, started, args.figures)
                rows.append(row)
                print(f"  {row['outcome']}: {fmt(row['frames_per_s'], '.2f')} frames/s, commit p50 "
                      f"{fmt(row['commit_p50_ms'], '.2f')} ms, {row['elections']} election(s), "
                      f"start-up {fmt(row['startup_to_first_frame_s'])} s, {fmt(row['failure_rows'], 'd')} failure "
                      f"row(s), {row['wall_s']:.0f} s", flush=True)
    finally:
        left = stop_pids(started, marker=str(workdir)) if workdir else []
        if left:
            print(f"killed {len(left)} process(es) left running: {left}", file=sys.stderr)
    text = table(rows)
    print()
    print(text)
    result = {"command": cmdline, "voters_setting": has_voters, "note": note, "machine": machine(), "rows": rows}
    write_json(args.json, result)
    if args.table:
        args.table.write_text(text)
    if args.plot:
        plot(rows, args.plot, f"{cmdline}\n{note}; {result['machine']['nproc']} cores, "
                              f"{result['machine']['date_utc']}")
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    exit_with(main)
