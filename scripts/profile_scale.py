"""Measure one large run: start-up, frames/s, commit latency, elections, and
the CPU and memory every node spends -- the figures issue 8 is judged by.

    PYTHONPATH=$PWD python scripts/profile_scale.py --agents 100 --voters 5 --frames 300 \
        [--burn] [--py-spy leader|learner|supervisor] [--out /tmp/prof]

It runs `python -m cluster.cli up` in a fresh run directory on free loopback
ports, samples every node's /proc (CPU seconds, RSS) while it runs, and prints
one JSON object.  frames/s and CPU per frame per node are measured between
the first committed frame and the last sample, so start-up is not counted in
them (summary.json's frames/s, which counts it, is given beside); so is
the supervisor's per frame (its cpu_s_supervisor also counts the start-up and
the report it writes at the end, which merges every node's files).
`--burn` keeps one other process spinning on a core (killed by pid at the
end); `--py-spy` records the stacks of one process (py-spy's raw format) for 20 s once
frames flow.  The machine may be shared: the load average and the share of
the CPUs used by processes other than this run are printed beside the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from benchlib import last_frame
from cluster.ports import free_base_port

TICKS = os.sysconf("SC_CLK_TCK")


def proc_cpu(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICKS
    except (OSError, IndexError, ValueError):
        return None


def proc_rss_mib(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def machine_busy() -> tuple[int, int]:
    with open("/proc/stat") as f:
        cpu = [int(x) for x in f.readline().split()[1:]]
    idle = cpu[3] + cpu[4]
    return sum(cpu) - idle, sum(cpu)


def pids(run: Path) -> dict[int, int]:
    out = {}
    for p in (run / "nodes").glob("*/pid"):
        try:
            out[int(p.parent.name)] = int(p.read_text())
        except (OSError, ValueError):
            pass
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--voters", type=int, default=0)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--burn", action="store_true", help="burn one core in another process meanwhile")
    ap.add_argument("--py-spy", choices=("leader", "learner", "voter", "supervisor"), help="profile one process")
    ap.add_argument("--out", type=Path, default=None, help="where to keep the run directory and profiles")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("extra", nargs="*", help="more options for `up` (after --)")
    args = ap.parse_args()

    out = args.out or Path(tempfile.mkdtemp(prefix="profile-scale-"))
    run = out / "run"
    if run.exists():
        shutil.rmtree(run)
    out.mkdir(parents=True, exist_ok=True)
    base = free_base_port("127.0.0.1", args.agents + 10)
    cmd = [sys.executable, "-m", "cluster.cli", "up", "--agents", str(args.agents), "--frames", str(args.frames),
           "--run-dir", str(run), "--base-port", str(base), "--quiet", *args.extra]
    if args.voters:
        cmd += ["--voters", str(args.voters)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.burn else None
    load0, busy0 = os.getloadavg()[0], machine_busy()
    began = time.monotonic()
    sup = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=open(out / "up.stderr", "wb"))
    first_frame_s = None
    cpu: dict[int, float] = {}
    rss: dict[int, float] = {}
    at_first: dict[int, float] = {}
    first_sample_frame = last_sample_frame = None
    last_cpu: dict[int, float] = {}
    spy = None
    sup_cpu = 0.0
    sup_at_first = sup_last = None  # the supervisor's CPU at the first frame and the last sample in the run
    t_first = t_last = 0.0
    timed_out = False
    try:
        while sup.poll() is None:
            if time.monotonic() - began > args.timeout:
                timed_out = True
                print(f"timed out after {args.timeout} s; stopping the run", file=sys.stderr)
                break
            frame = last_frame(run / "nodes" / "0" / "positions.csv")
            node_pids = pids(run)
            for node, pid in node_pids.items():
                c, r = proc_cpu(pid), proc_rss_mib(pid)
                if c is not None:
                    cpu[node] = c
                if r is not None:
                    rss[node] = max(rss.get(node, 0.0), r)
            sup_cpu = proc_cpu(sup.pid) or sup_cpu
            if frame is not None and frame >= 1:
                if first_frame_s is None:
                    first_frame_s = time.monotonic() - began
                    at_first, first_sample_frame = dict(cpu), frame
                    sup_at_first, t_first = sup_cpu, time.monotonic()
                if frame < args.frames:
                    last_cpu, last_sample_frame = dict(cpu), frame
                    sup_last, t_last = sup_cpu, time.monotonic()
                if args.py_spy and spy is None and frame >= 20:
                    spy = start_py_spy(args.py_spy, run, sup.pid, out)
            time.sleep(0.2)
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
        if spy is not None and spy.poll() is None:
            spy.send_signal(signal.SIGINT)
            spy.wait(timeout=30)
        if sup.poll() is None:
            sup.send_signal(signal.SIGTERM)
            try:
                sup.wait(timeout=120)
            except subprocess.TimeoutExpired:
                sup.kill()  # its nodes stop on their own (--exit-with-parent)
                sup.wait()
    wall = time.monotonic() - began
    load1, busy1 = os.getloadavg()[0], machine_busy()
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    events = summary.get("event_counts", {})
    frames_between = (last_sample_frame or 0) - (first_sample_frame or 0)
    steady = {n: last_cpu[n] - at_first.get(n, 0.0) for n in last_cpu}
    own_cpu = sum(cpu.values()) + sup_cpu
    total_busy = (busy1[0] - busy0[0]) / TICKS
    result = {
        "command": " ".join(cmd[1:]),
        "agents": args.agents, "voters": args.voters or "default", "burn": args.burn,
        "first_frame_s": first_frame_s,
        "frames": summary.get("frames"),
        # While framing (between the samples at the first committed frame and the
        # last before the end), as bench_scale.py counts; summary.json's figure
        # runs from the first node's start, so it counts the start-up too.
        "frames_per_second": frames_between / (t_last - t_first) if t_last > t_first else None,
        "frames_per_second_summary": summary.get("frames_per_second"),
        "commit_latency_ms": {k: (summary.get("commit_latency_ms") or {}).get(k) for k in ("p50", "p99")},
        "elections": summary.get("elections"),
        "candidate_events": events.get("candidate"),
        "cpu_ms_per_frame_per_node": (1000 * sum(steady.values()) / len(steady) / frames_between)
        if steady and frames_between > 0 else None,
        "cpu_ms_per_frame_leader_max": (1000 * max(steady.values()) / frames_between)
        if steady and frames_between > 0 else None,
        # The figure that decides how many agents these cores hold: CPU per frame by role.
        "cpu_ms_per_frame_by_role": _by_role(steady, frames_between, args.voters, _leader(run)),
        "cpu_s_nodes_total": round(sum(cpu.values()), 2),
        "cpu_s_supervisor": round(sup_cpu, 2),  # start-up and the report (merging every node's files) included
        "cpu_ms_per_frame_supervisor": (1000 * (sup_last - sup_at_first) / frames_between)
        if sup_last is not None and sup_at_first is not None and frames_between > 0 else None,
        "cpu_cores_supervisor_while_framing": round((sup_last - sup_at_first) / (t_last - t_first), 3)
        if sup_last is not None and sup_at_first is not None and t_last > t_first else None,
        "rss_mib_per_node": {"median": _median(list(rss.values())), "max": max(rss.values(), default=None)},
        "wall_s": round(wall, 1),
        "machine": {"cores": os.cpu_count(), "loadavg_start": load0, "loadavg_end": load1,
                    "cpu_s_busy_total": round(total_busy, 1),
                    "cpu_s_busy_others": round(total_busy - own_cpu - (wall if args.burn else 0), 1)},
        "run_dir": str(run),
        "timed_out": timed_out,
        "last_frame_seen": last_frame(run / "nodes" / "0" / "positions.csv"),
    }
    print(json.dumps(result, indent=1))
    return 0 if sup.returncode == 0 else 1


def start_py_spy(which: str, run: Path, sup_pid: int, out: Path) -> subprocess.Popen | None:
    exe = shutil.which("py-spy")
    if exe is None:
        print("py-spy is not installed (pip install py-spy)", file=sys.stderr)
        return None
    pid = sup_pid
    if which != "supervisor":
        statuses = {}
        for node, p in pids(run).items():
            statuses[node] = p
        leader = _leader(run)
        if which == "leader" and leader is not None:
            pid = statuses[leader]
        elif which == "voter":
            pid = statuses[next(n for n in sorted(statuses) if n != leader)]
        else:
            pid = statuses[max(statuses)]
    stacks = out / f"py-spy-{which}.txt"  # collapsed stacks: `frame;frame;... count` per line
    return subprocess.Popen([exe, "record", "--pid", str(pid), "--duration", "20", "--rate", "200", "--nonblocking",
                             "--format", "raw", "-o", str(stacks)],
                            stdout=subprocess.DEVNULL, stderr=open(out / f"py-spy-{which}.log", "wb"))


def _leader(run: Path) -> int | None:
    leader = None
    for p in (run / "nodes").glob("*/events.csv"):
        for line in p.read_text().splitlines():
            if ",leader," in line:
                leader = int(p.parent.name)
    return leader


def _by_role(steady: dict[int, float], frames: int, voters: int | None, leader: int | None) -> dict | None:
    """CPU ms per frame of the leader, and the median (and max) of the other voters and of the learners."""
    if not steady or frames <= 0:
        return None
    per = {n: 1000 * s / frames for n, s in steady.items()}
    voting = [n for n in per if voters is None or n < voters]
    followers = [per[n] for n in voting if n != leader]
    learners = [per[n] for n in per if n not in voting]
    role = lambda xs: {"median": _median(xs, 3), "max": round(max(xs), 3), "n": len(xs)} if xs else None  # noqa: E731
    return {"leader": round(per[leader], 3) if leader in per else None,
            "followers": role(followers), "learners": role(learners)}


def _median(values: list[float], digits: int = 1):
    values = sorted(values)
    return round(values[len(values) // 2], digits) if values else None


if __name__ == "__main__":
    sys.exit(main())
