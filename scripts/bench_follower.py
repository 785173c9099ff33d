"""CPU per frame of a learner (a follower that does not vote) in a large
swarm, without starting the whole swarm.

    PYTHONPATH=$PWD python scripts/bench_follower.py [--agents 100] [--voters 5] [--learners 3]
        [--seconds 20] [--warmup-frames 30] [--control leader|agents] [--status-every 1.0]
        [--code CHECKOUT] [--py-spy | --cprofile] [--out DIR]

It starts real node processes (`python -m rafting.node_cli`, as the
supervisor does, with the same settings `up` would give): the `voters`
first agents and the last `learners` agents of a swarm of `agents`.  The
agents in between are never started -- the leader knows them, keeps trying
to reach them and computes their steps, so the swarm it replicates, the
entries it sends and the state every node applies are those of the whole
swarm; only the other learners' processes (and the CPU they would take) are
missing.  Once frames flow it reads each started node's CPU time twice,
`seconds` apart -- /proc/PID/schedstat, to the nanosecond (utime+stime in
/proc/PID/stat count in 10 ms ticks; the user/system split is taken from
them) -- and the frame each has written (its positions.csv), and prints
one JSON object: CPU milliseconds per applied frame of every learner (and
of the voters, for scale), frames/s with the load average beside it.
Frames/s depends on the machine's load; CPU per frame less so, but a
crowded machine inflates it too (caches, preemption, and the costs that
come per second rather than per frame spread over fewer frames), so
compare two checkouts (--code) minutes apart, not across hours.

It asks each learner for its status once a second, as the supervisor
does.  What it leaves out: the CPU contention of 100 processes on 2 cores
(a starved learner's loop batches more per wake-up, so its CPU per frame
may be somewhat lower there).  `--py-spy` records the first
learner's stacks (py-spy's raw format, only while it holds the GIL: a
learner is mostly idle or in fsync) over the measuring window into --out;
`python scripts/stacks_top.py FILE` sums them.  `--cprofile` runs it under
cProfile on its CPU clock instead (its own figure then carries the
profiler's cost, and a slowed learner is sent entries again: read the
profile for shares, the other learners for the figure).  Every process it
starts is stopped by pid at the end, and its directory removed unless
--out was given.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from benchlib import last_frame  # noqa: E402
from cluster.ports import free_base_port  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")

# A node under cProfile, timed by its own CPU clock: SIGUSR1 starts the
# profile, SIGUSR2 stops it and writes it to the file named first.
PROFILED_NODE = """
import cProfile, signal, sys, time
from rafting import node_cli
out, profile = sys.argv[1], cProfile.Profile(time.process_time)
signal.signal(signal.SIGUSR1, lambda *_: profile.enable())
signal.signal(signal.SIGUSR2, lambda *_: (profile.disable(), profile.dump_stats(out)))
sys.exit(node_cli.main(sys.argv[2:]))
"""


def proc_cpu(pid: int) -> tuple[float, float, float] | None:
    """utime and stime of a process (in clock ticks: 10 ms steps), and the
    CPU time the scheduler counted for it (/proc/PID/schedstat, in ns:
    their sum, to the nanosecond), in seconds."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/schedstat") as f:
            ran = int(f.read().split()[0]) / 1e9
        return int(fields[11]) / TICKS, int(fields[12]) / TICKS, ran
    except (OSError, IndexError, ValueError):
        return None


def poll_status(addresses: list[tuple[str, int]], token: str, every: float, stop: threading.Event) -> None:
    """What the supervisor asks of a learner: its status, every `every` s."""
    from rafting.net import AdminClient

    async def run() -> None:
        clients = [AdminClient(a, "rafting", token, timeout=1.0) for a in addresses]
        try:
            while not stop.is_set():
                for client in clients:
                    try:
                        await client.request({"op": "status"})
                    except Exception as exc:  # noqa: BLE001 - a slow node only loses a poll
                        print(f"status of {client.addr}: {exc}", file=sys.stderr)
                await asyncio.sleep(every)
        finally:
            for client in clients:
                await client.close()

    asyncio.run(run())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--voters", type=int, default=5)
    ap.add_argument("--learners", type=int, default=3, help="how many learners to start (the last ids)")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the measuring window")
    ap.add_argument("--warmup-frames", type=int, default=30, help="frames every learner applies before measuring")
    ap.add_argument("--control", choices=("leader", "agents"), default="leader")
    ap.add_argument("--fsync", choices=("always", "never"), default="always")
    ap.add_argument("--py-spy", action="store_true", help="record the first learner's stacks meanwhile")
    ap.add_argument("--cprofile", action="store_true",
                    help="run the first learner under cProfile (CPU clock) over the window, into --out/learner.prof; "
                         "its CPU figure then includes the profiler's overhead")
    ap.add_argument("--out", type=Path, help="keep the nodes' directories (and the profile) here")
    ap.add_argument("--timeout", type=float, default=180.0, help="give up if frames do not flow by then")
    ap.add_argument("--code", type=Path, default=ROOT,
                    help="the checkout whose nodes to run (default: this one; e.g. another worktree, for a "
                         "before/after on the same machine minutes apart)")
    ap.add_argument("--status-every", type=float, default=1.0, metavar="S",
                    help="ask every learner for its status every S seconds, as the supervisor does "
                         "(cluster/supervisor/watch.py POLL_OTHERS_S); 0: never")
    args = ap.parse_args()
    if not 0 < args.voters < args.agents or args.voters + args.learners > args.agents:
        ap.error("need 0 < voters < agents and voters + learners <= agents")

    out = args.out or Path(tempfile.mkdtemp(prefix="bench-follower-"))
    out.mkdir(parents=True, exist_ok=True)
    token = out / "token"
    token.write_text(secrets.token_hex(16) + "\n")
    base = free_base_port("127.0.0.1", args.agents)
    voters = list(range(args.voters))
    learners = list(range(args.agents - args.learners, args.agents))
    common = ["--agents", str(args.agents), "--voters", str(args.voters), "--base-port", str(base),
              "--control", args.control, "--fsync", args.fsync, "--token-file", str(token),
              "--exit-with-parent", str(os.getpid()), "--log-level", "WARNING"]
    env = dict(os.environ, PYTHONPATH=str(args.code.resolve()))
    procs: dict[int, subprocess.Popen] = {}
    spy = None
    try:
        for node in voters + learners:
            node_dir = out / "nodes" / str(node)
            node_dir.mkdir(parents=True, exist_ok=True)
            head = ["-c", PROFILED_NODE, str(out / "learner.prof")] if args.cprofile and node == learners[0] else \
                ["-m", "rafting.node_cli"]
            with open(node_dir / "node.log", "ab") as log:
                procs[node] = subprocess.Popen(
                    [sys.executable, *head, "--id", str(node), "--data-dir", str(node_dir), *common],
                    cwd=args.code, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)

        def frames() -> dict[int, int | None]:
            return {n: last_frame(out / "nodes" / str(n) / "positions.csv") for n in procs}

        began = time.monotonic()
        while min((f or 0) for n, f in frames().items() if n in learners) < args.warmup_frames:
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() - began > args.timeout:
                raise SystemExit(f"frames did not flow (dead nodes: {dead}); see {out}/nodes/*/node.log")
            time.sleep(0.2)

        if args.py_spy:
            exe = shutil.which("py-spy")
            if exe is None:
                print("py-spy is not installed", file=sys.stderr)
            else:
                spy = subprocess.Popen([exe, "record", "--pid", str(procs[learners[0]].pid), "--duration",
                                        str(int(args.seconds)), "--rate", "200", "--nonblocking", "--gil", "--format", "raw",
                                        "-o", str(out / "py-spy-learner.txt")],
                                       stdout=subprocess.DEVNULL, stderr=open(out / "py-spy.log", "wb"))
        stop_polling = threading.Event()
        poller = threading.Thread(target=poll_status, daemon=True,
                                  args=([("127.0.0.1", base + n) for n in learners], token.read_text().strip(),
                                        args.status_every, stop_polling)) if args.status_every > 0 else None
        if poller is not None:
            poller.start()
        if args.cprofile:
            procs[learners[0]].send_signal(signal.SIGUSR1)
        load0 = os.getloadavg()[0]
        f0, c0, t0 = frames(), {n: proc_cpu(p.pid) for n, p in procs.items()}, time.monotonic()
        time.sleep(args.seconds)
        f1, c1, t1 = frames(), {n: proc_cpu(p.pid) for n, p in procs.items()}, time.monotonic()
        load1 = os.getloadavg()[0]
        if poller is not None:
            stop_polling.set()
            poller.join(timeout=5)
        if args.cprofile:
            procs[learners[0]].send_signal(signal.SIGUSR2)
            time.sleep(1.0)  # the node writes the profile at its next turn (it wakes at least every tick)
        if spy is not None:
            spy.wait(timeout=args.seconds + 30)
    finally:
        if spy is not None and spy.poll() is None:
            spy.kill()
            spy.wait()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def per_frame(nodes: list[int], part: slice = slice(2, 3)) -> dict[str, float | None]:
        """CPU ms per frame of each node: the scheduler's count (or user or system time)."""
        out_ = {}
        for n in nodes:
            frames_ = (f1[n] or 0) - (f0[n] or 0)
            cpu = None if c0[n] is None or c1[n] is None else sum(c1[n][part]) - sum(c0[n][part])
            out_[str(n)] = round(1000 * cpu / frames_, 3) if cpu is not None and frames_ > 0 else None
        return out_

    learner_ms = per_frame(learners)
    values = [v for v in learner_ms.values() if v is not None]
    frames_learner = (f1[learners[0]] or 0) - (f0[learners[0]] or 0)
    result = {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "code": str(args.code.resolve()), "agents": args.agents, "voters": args.voters,
        "learners_started": learners, "control": args.control,
        "window_s": round(t1 - t0, 2), "frames_in_window": frames_learner,
        "frames_per_second": round(frames_learner / (t1 - t0), 2),
        "learner_cpu_ms_per_frame": learner_ms,
        "learner_cpu_ms_per_frame_median": round(statistics.median(values), 3) if values else None,
        "learner_cpu_ms_per_second_median": round(statistics.median(values) * frames_learner / (t1 - t0), 2)
        if values else None,
        "learner_user_ms_per_frame": per_frame(learners, slice(0, 1)),
        "learner_system_ms_per_frame": per_frame(learners, slice(1, 2)),
        "voter_cpu_ms_per_frame": per_frame(voters),
        "status_every_s": args.status_every,
        "loadavg": [load0, load1], "cores": os.cpu_count(),
        "profile": [str(out / f) for f, on in (("py-spy-learner.txt", args.py_spy), ("learner.prof", args.cprofile))
                    if on],
    }
    print(json.dumps(result, indent=1))
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
