"""The supervisor's own cost of watching N nodes, apart from the cluster's
health: its CPU-seconds per second and the status requests it sends.

    PYTHONPATH=$PWD python scripts/bench_supervisor.py --agents 100 --seconds 30

A real cluster makes this figure noisy: on a loaded machine the leader
changes, and a supervisor that finds no leader asks everyone.  Here the
nodes are stand-ins in one helper process: N loopback listeners that do the
admin handshake and answer every status request as a node of that size would
(node 0 leads, its frame advancing at 10 Hz, its answer carrying the
progress of N-1 followers; the others answer as learners), counting what
they are asked.  The supervisor (cluster/supervisor/supervisor.py's main loop, the
VoterKeeper included) runs in this process for --seconds over those
addresses; its processes are ForkedProcs of a real zygote (cluster/supervisor/zygote.py)
whose pids are the helper's, so each `running` costs what it costs for real.
Run it with PYTHONPATH at an older tree to compare (the interface used is
the same since the zygote came).  Prints one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TOKEN = "b" * 32
CLUSTER_ID = "bench-supervisor"


# --- the stand-ins (the helper process) ---------------------------------------------------


def status_of(node: int, agents: int, voters: int, frame: int) -> dict:
    members = list(range(agents))
    lead = node == 0
    return {"id": node, "role": "leader" if lead else "follower", "term": 2, "leader": 0, "commit": frame + 5,
            "applied": frame + 5, "last_index": frame + 5, "lost_tail_term": 0, "voters": members[:voters],
            "learners": members[voters:], "pid": os.getpid(), "address": f"127.0.0.1:{node}", "frame": frame,
            "initialized": True, "formation": members, "agents": members, "max_error": 1e-3,
            "progress": {str(p): frame + 5 for p in members if p != node} if lead else {}, "silent": [],
            "latency_ms": {"count": 100, "p50": 1.0, "p90": 2.0, "p99": 3.0} if lead else {},
            "snapshot_index": 0, "membership": "voter" if node < voters else "learner", "config_index": 1}


async def serve(agents: int, voters: int, base_port: int, counts_file: Path) -> None:
    from rafting.net.admin import serve_admin
    from rafting.net.connection import Connection
    from rafting.net.handshake import server_handshake

    began = time.monotonic()
    counts = [0] * agents
    dials = [0] * agents

    def handler(node: int):
        async def accept(reader, writer):
            conn = Connection(reader, writer)
            dials[node] += 1
            try:
                await server_handshake(conn, cluster_id=CLUSTER_ID, token=TOKEN, node_id=node, admin_allowed=True)
                conn.authenticated()

                def on_admin(request: dict) -> dict:
                    counts[node] += 1
                    return status_of(node, agents, voters, int((time.monotonic() - began) * 10))

                await serve_admin(conn, on_admin)
            except Exception:  # noqa: BLE001 - the supervisor hung up
                pass
            finally:
                conn.abort()
        return accept

    servers = [await asyncio.start_server(handler(n), "127.0.0.1", base_port + n) for n in range(agents)]
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    print("ready", flush=True)
    await stop.wait()
    for s in servers:
        s.close()
    counts_file.write_text(json.dumps({"counts": counts, "dials": dials, "seconds": time.monotonic() - began}))


# --- the supervisor (this process) ------------------------------------------------------------


async def watch(agents: int, voters: int, base_port: int, seconds: float, helper_pid: int, work: Path) -> dict:
    from cluster.rundir import RunDir
    from cluster.supervisor.supervisor import NodeProc, Supervisor
    from cluster.supervisor.zygote import ForkedProc, Zygote
    from rafting.settings import ClusterSettings, Settings

    run = RunDir(work / "run")
    run.path.mkdir(parents=True, exist_ok=True)
    settings = Settings(cluster=ClusterSettings(agents=agents, voters=voters, base_port=base_port,
                                                cluster_id=CLUSTER_ID))
    run.config_file.write_text(settings.to_toml())
    run.token_file.write_text(TOKEN + "\n")
    sup = Supervisor(run, settings, live=False, duration=seconds)
    if hasattr(sup, "_loop"):
        sup._loop = asyncio.get_running_loop()
    zygote = Zygote(run.path)
    try:
        sup.nodes = {n: NodeProc(n, ForkedProc(zygote, helper_pid)) for n in range(agents)}
        cpu0, wall0 = time.process_time(), time.monotonic()
        await sup._main_loop()
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        for task in list(sup._tasks):
            task.cancel()
        for node in sup.nodes.values():
            if node.client is not None:
                await node.client.close()
    finally:
        sup.events.close()
        zygote.close()
    return {"cpu_s": round(cpu, 2), "wall_s": round(wall, 2), "leader_seen": sup.leader, "frame_seen": sup.frame}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--voters", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--serve", type=int, metavar="BASE_PORT", help=argparse.SUPPRESS)
    ap.add_argument("--counts", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    import uvloop

    if args.serve:
        uvloop.run(serve(args.agents, args.voters, args.serve, args.counts))
        return 0
    from cluster.ports import free_base_port

    work = Path(tempfile.mkdtemp(prefix="bench-supervisor-"))
    base = free_base_port("127.0.0.1", args.agents)
    counts_file = work / "counts.json"
    helper = subprocess.Popen([sys.executable, __file__, "--serve", str(base), "--agents", str(args.agents),
                               "--voters", str(args.voters), "--counts", str(counts_file)],
                              stdout=subprocess.PIPE, text=True)
    try:
        if helper.stdout.readline().strip() != "ready":
            raise SystemExit("the stand-ins did not start")
        result = uvloop.run(watch(args.agents, args.voters, base, args.seconds, helper.pid, work))
    finally:
        helper.send_signal(signal.SIGTERM)
        helper.wait(timeout=30)
    seen = json.loads(counts_file.read_text())
    shutil.rmtree(work, ignore_errors=True)
    counts, wall = seen["counts"], result["wall_s"]
    print(json.dumps({
        "agents": args.agents, "voters": args.voters, **result,
        "supervisor_cores": round(result["cpu_s"] / wall, 4),
        "leader_requests_per_s": round(counts[0] / wall, 1),
        "other_requests_per_s": round(sum(counts[1:]) / wall, 1),
        "dials": sum(seen["dials"]),  # connections the supervisor opened (one per node is the least)
        "loadavg": os.getloadavg()[0],
        "pythonpath": os.environ.get("PYTHONPATH", ""),
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
