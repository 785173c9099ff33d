"""Every learner's CPU per frame in a real 100-agent cluster (5 voters).

    PYTHONPATH=$PWD python scripts/learner_cpu_in_cluster.py CHECKOUT RUN_DIR [PY_SPY_OUT [py-spy options]]

Starts `python -m cluster.cli up --agents 100 --voters 5 --frames 3000` from
CHECKOUT (its code: a before/after on the same machine), waits for frame 30,
reads every node's /proc/PID/schedstat (CPU time, ns) and the frame in its
positions.csv twice, 10 s apart, prints one JSON line (learners' median and
p10/p90 ms per frame, frames/s, each voter's ms per frame, the load
average), and takes the cluster down (`cluster.cli down`).  With PY_SPY_OUT,
py-spy records learner 50 over the window (raw format).  One run is 100
processes on the machine for about a minute: the machine may be shared.
"""
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

code, run = Path(sys.argv[1]), Path(sys.argv[2])
from cluster.launch import free_base_port  # noqa: E402  (the installed project; the nodes run `code`)

base = free_base_port("127.0.0.1", 110)
env = dict(os.environ, PYTHONPATH=str(code))
up = subprocess.Popen([sys.executable, "-m", "cluster.cli", "up", "--agents", "100", "--voters", "5", "--frames", "3000",
                       "--run-dir", str(run), "--base-port", str(base), "--quiet"], cwd=code, env=env,
                      stdout=subprocess.DEVNULL, stderr=open(f"{run}.err", "wb"))
def last_frame(p):
    try:
        lines = p.read_bytes()[-4096:].split(b"\n")[:-1]
    except OSError:
        return None
    for l in reversed(lines):
        h = l.split(b",", 1)[0]
        if h.isdigit():
            return int(h)
def ran(pid):
    try:
        return int(open(f"/proc/{pid}/schedstat").read().split()[0]) / 1e9
    except OSError:
        return None
try:
    t = time.monotonic()
    while (last_frame(run / "nodes/99/positions.csv") or 0) < 30:
        if time.monotonic() - t > 240 or up.poll() is not None:
            raise SystemExit("no frames")
        time.sleep(1)
    time.sleep(5)
    pids = {n: int((run / f"nodes/{n}/pid").read_text()) for n in range(100)}
    load0 = os.getloadavg()[0]
    c0 = {n: ran(p) for n, p in pids.items()}; f0 = {n: last_frame(run / f"nodes/{n}/positions.csv") for n in pids}; t0 = time.monotonic()
    spy = None
    if len(sys.argv) > 3:
        spy = subprocess.Popen(["py-spy", "record", "--pid", str(pids[50]), "--duration", "10", "--rate", "250",
                                "--nonblocking", "--format", "raw", "-o", sys.argv[3]] + sys.argv[4:],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(10)
    if spy is not None:
        spy.wait(timeout=30)
    c1 = {n: ran(p) for n, p in pids.items()}; f1 = {n: last_frame(run / f"nodes/{n}/positions.csv") for n in pids}; t1 = time.monotonic()
    load1 = os.getloadavg()[0]
    per = {n: 1000 * (c1[n] - c0[n]) / (f1[n] - f0[n]) for n in range(5, 100) if c0[n] and c1[n] and f1[n] and f0[n] is not None and f1[n] > f0[n]}
    vot = {n: round(1000 * (c1[n] - c0[n]) / (f1[n] - f0[n]), 2) for n in range(5) if c0[n] and c1[n] and f1[n] and f0[n] is not None and f1[n] > f0[n]}
    print(json.dumps({"code": str(code), "learners_measured": len(per),
                      "learner_ms_per_frame_median": round(statistics.median(per.values()), 3),
                      "learner_ms_per_frame_p10_p90": [round(sorted(per.values())[int(len(per) * q)], 3) for q in (0.1, 0.9)],
                      "frames_per_s": round((f1[99] - f0[99]) / (t1 - t0), 2),
                      "learner_ms_per_s_median": round(statistics.median(1000 * (c1[n] - c0[n]) / (t1 - t0) for n in per), 2),
                      "voter_ms_per_frame": vot, "loadavg": [load0, load1]}))
finally:
    subprocess.run([sys.executable, "-m", "cluster.cli", "down", "--run-dir", str(run)], cwd=code, env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
    try:
        up.wait(timeout=60)
    except subprocess.TimeoutExpired:
        up.kill()
