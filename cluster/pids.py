"""Whose pid is it?  Checking a pid file before signalling what it names.

A pid file outlives its process: after a crash, a reboot or a long pause the
number it holds may belong to somebody else's process (pids are reused), and
`kill $(cat pid)` would then stop an unrelated program.  So nothing in
`cluster/` signals a pid read from a file before `ours()` says the process is
a rafting process of *this* run:

- a node: its command line runs `rafting.node_cli` (or `rafting-node`, or
  `cluster.supervisor.zygote`, whose command line a forked node keeps) and names a path
  inside this run's directory (its `--data-dir`, `--config`; the zygote's
  run directory);
  relative paths are resolved against the process's own working directory;
- the supervisor: its command line runs `cluster.cli` (or `rafting-cluster`),
  and either names this run's directory or -- a foreground `up` need not
  name it -- the process started before its pid file was written (a reused
  pid belongs to a process started later).

Processes the supervisor started itself are signalled through their
`Popen`, which never signals a child that has been reaped (only then can
its pid be reused).  Linux only (/proc); elsewhere nothing is `ours()`.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from pathlib import Path

log = logging.getLogger(__name__)

NODE_MARKERS = ("rafting.node_cli", "rafting-node", "cluster.supervisor.zygote")  # a forked node keeps the zygote's
SUPERVISOR_MARKERS = ("cluster.cli", "rafting-cluster")
_START_SLACK = 2.0  # s: /proc/stat's boot time is whole seconds


def cmdline(pid: int) -> list[str] | None:
    """The argument vector of `pid`, or None if it cannot be read."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            raw = f.read()
    except OSError:
        return None
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a] or None


def start_time(pid: int) -> float | None:
    """When `pid` started, in seconds since the epoch (None if unknown)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open("/proc/stat") as f:
            btime = next(int(line.split()[1]) for line in f if line.startswith("btime "))
        return btime + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _names_dir(pid: int, argv: list[str], run_path: Path) -> bool:
    try:
        cwd = Path(os.readlink(f"/proc/{pid}/cwd"))
    except OSError:
        cwd = None
    root = Path(os.path.realpath(run_path))
    for arg in argv[1:]:
        text = arg.split("=", 1)[1] if arg.startswith("--") and "=" in arg else arg
        if "/" not in text and text not in (".", ".."):
            continue
        path = Path(text)
        if not path.is_absolute():
            if cwd is None:
                continue
            path = cwd / path
        resolved = Path(os.path.realpath(path))
        if resolved == root or root in resolved.parents:
            return True
    return False


def _runs(argv: list[str], markers: tuple[str, ...]) -> bool:
    return any(any(m in Path(a).name or a == m for m in markers) for a in argv[:3])


def is_node(pid: int, run_path: Path) -> bool:
    """Is `pid` a rafting node of the run in `run_path`?"""
    argv = cmdline(pid)
    return argv is not None and _runs(argv, NODE_MARKERS) and _names_dir(pid, argv, run_path)


def is_supervisor(pid: int, run_path: Path, pid_file: Path) -> bool:
    """Is `pid` the supervisor of the run in `run_path` (whose pid file is
    `pid_file`)?"""
    argv = cmdline(pid)
    if argv is None or not _runs(argv, SUPERVISOR_MARKERS):
        return False
    if _names_dir(pid, argv, run_path):
        return True
    started = start_time(pid)
    try:
        written = pid_file.stat().st_mtime
    except OSError:
        return False
    return started is not None and started <= written + _START_SLACK


def signal_if_ours(pid: int | None, sig: int, run_path: Path, what: str) -> bool:
    """Send `sig` to the node `pid` only if it is a node of this run; say
    (in the log) when a pid file named somebody else.  True if sent."""
    if not pid:
        return False
    if not is_node(pid, run_path):
        log.warning("not signalling pid %d (%s): it is not a rafting node of %s", pid, what, run_path)
        return False
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        return False
    return True


def stop_strays(run, grace: float = 5.0) -> list[tuple[int, int]]:
    """Stop what is left of `run`'s nodes (a RunDir) by their pid files, ours
    only: SIGCONT first (a stopped node acts on no other signal) and SIGTERM,
    SIGKILL for any still there after `grace` s.  Returns the (node, pid) of
    those that were running."""
    left = [(n, pid) for n in run.node_ids() if (pid := run.node_pid(n)) is not None]
    for node_id, pid in left:
        signal_if_ours(pid, signal.SIGCONT, run.path, f"node {node_id}")
        signal_if_ours(pid, signal.SIGTERM, run.path, f"node {node_id}")
    deadline = time.monotonic() + grace
    while any(run.node_pid(n) == pid for n, pid in left) and time.monotonic() < deadline:
        time.sleep(0.05)
    for node_id, pid in left:
        if run.node_pid(node_id) == pid:
            signal_if_ours(pid, signal.SIGKILL, run.path, f"node {node_id}")
    return left
