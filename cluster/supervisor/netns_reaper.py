"""A `--netns` run's network outliving a SIGKILLed supervisor: the reaper,
a small process of its own started before the first namespace exists, waits
for the supervisor to end however it ends, stops any node left behind, and
deletes every namespace and link the run made (cluster/supervisor/netns.py)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from cluster.supervisor import netns
from cluster.supervisor.netns import REAPER_PID_FILE


def start_reaper(run_path: Path, supervisor_pid: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "cluster.supervisor.netns_reaper", "reap", str(run_path), str(supervisor_pid)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=open(Path(run_path) / "netns-reaper.log", "ab"), start_new_session=True)
    (Path(run_path) / REAPER_PID_FILE).write_text(f"{proc.pid}\n")
    return proc


def cleanup(run_path: Path, node_pids=()) -> list[str]:
    """Wait (a little) for the nodes to exit, then delete what the run made."""
    from cluster.rundir import alive

    deadline = time.monotonic() + 10.0
    while any(alive(p) for p in node_pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    network = netns.Network.load(run_path)
    if network is None:
        return []
    problems = network.destroy()
    (Path(run_path) / netns.STATE_FILE).unlink(missing_ok=True)
    return problems


def _reap(run_path: Path, supervisor_pid: int) -> int:
    from cluster.pids import stop_strays
    from cluster.rundir import RunDir, alive

    while alive(supervisor_pid):
        time.sleep(0.25)
    run = RunDir(run_path)
    # The nodes follow their supervisor on their own (the parent-death signal,
    # the parent watch); one that did not -- stopped where no kernel help
    # reached it, say -- is resumed and stopped here, before its namespace goes.
    stop_strays(run)
    problems = cleanup(run_path, [run.pid(n) for n in run.node_ids()])
    for line in problems:
        print(line, file=sys.stderr)
    (Path(run_path) / REAPER_PID_FILE).unlink(missing_ok=True)
    return 1 if problems else 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "reap":
        sys.exit(_reap(Path(sys.argv[2]), int(sys.argv[3])))
    print("usage: python -m cluster.supervisor.netns_reaper reap RUN_DIR SUPERVISOR_PID", file=sys.stderr)
    sys.exit(2)
