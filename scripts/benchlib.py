"""What the benchmark scripts share: a node's last written frame,
percentiles, the command line they ran, the machine they ran on, JSON
results, and stopping processes by pid.

The scripts import it as `from benchlib import ...`: `python scripts/X.py`
puts the script's own directory first on sys.path, and `rafting` and
`cluster` (with the process-cluster harness, cluster/testbed/) come from the
installed project, so no script edits sys.path or imports tests/.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import signal
import statistics
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rafting", "numpy", "msgpack", "uvloop", "matplotlib", "pysyncobj")


# --- settings -----------------------------------------------------------------------


def raft_overrides(pairs: list[str]) -> dict:
    """`KEY=VALUE` pairs of the [raft] table (heartbeat_ms=20, adaptive_timeout=false),
    each VALUE read as its field's type; a wrong key or value is refused."""
    import dataclasses

    from rafting.settings import RaftTable

    types = {f.name: f.type for f in dataclasses.fields(RaftTable)}
    out: dict = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        kind = types.get(key)
        if not sep or kind is None:
            raise SystemExit(f"--raft {pair!r}: want KEY=VALUE with KEY one of {', '.join(types)}")
        kind = kind if isinstance(kind, type) else {"bool": bool, "int": int, "float": float}.get(str(kind), str)
        if kind is bool:
            if value.lower() not in ("true", "false"):
                raise SystemExit(f"--raft {pair!r}: {key} is true or false")
            out[key] = value.lower() == "true"
        else:
            try:
                out[key] = kind(value)
            except ValueError:
                raise SystemExit(f"--raft {pair!r}: {key} wants a {kind.__name__}") from None
    return out


# --- figures ------------------------------------------------------------------------


def last_frame(path: Path) -> int | None:
    """The frame of the last complete row of a node's positions.csv (its
    tail is read: the file grows by a row per agent per frame)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().split(b"\n")[:-1]
    except OSError:
        return None
    for line in reversed(lines):
        head = line.split(b",", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def percentile(values: list[float], q: float) -> float:
    """The nearest-rank percentile (q in 0..1) of a non-empty list."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(len(ordered) * q))]


def spread(values: list[float | None]) -> dict:
    """median, p90, p99, max (and n, and how many were None: timed out)."""
    got = [v for v in values if v is not None]
    out = {"n": len(got), "missing": len(values) - len(got)}
    if got:
        out |= {"median": statistics.median(got), "p90": percentile(got, 0.9), "p99": percentile(got, 0.99),
                "max": max(got)}
    return out


def spread_line(name: str, values: list[float | None], unit: str = "ms") -> str:
    s = spread(values)
    if not s["n"]:
        return f"{name:<44} no samples" + (f" ({s['missing']} timed out)" if s["missing"] else "")
    text = (f"{name:<44} median {s['median']:8.1f}  p90 {s['p90']:8.1f}  p99 {s['p99']:8.1f}  "
            f"max {s['max']:8.1f} {unit}  (n={s['n']})")
    return text + (f"  {s['missing']} timed out" if s["missing"] else "")


# --- the run ------------------------------------------------------------------------


def command_line(argv: list[str] | None) -> str:
    """The command that ran, as one would type it from the repository root."""
    script = Path(sys.argv[0])
    try:
        script = script.resolve().relative_to(ROOT)
    except ValueError:
        pass
    return "python " + " ".join(shlex.quote(a) for a in [str(script), *(sys.argv[1:] if argv is None else argv)])


def write_json(path: Path | None, data: dict) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
    os.replace(tmp, path)


def package_versions() -> dict[str, str | None]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def machine() -> dict:
    """nproc, CPU model, kernel, Python, packages, load, the commit measured."""
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return {"date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "nproc": os.cpu_count(),
            "cpu": model, "kernel": platform.release(), "python": platform.python_version(),
            "packages": package_versions(), "loadavg": load, "commit": commit, "dirty": dirty}


# --- processes ------------------------------------------------------------------------


def interruptible() -> None:
    """Ctrl-C and SIGTERM both raise KeyboardInterrupt, so that the script's
    `finally` stops what it started -- also when it was started in the
    background, where the shell leaves SIGINT ignored."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, interrupt)


def exit_with(main) -> None:
    """A script's end: exit with what `main()` returns, 130 after Ctrl-C
    (its `finally` blocks have stopped what it started)."""
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)


def signal_pid(pid: int, sig: int) -> bool:
    try:
        os.kill(pid, sig)
        return True
    except ProcessLookupError:
        return False


def pid_alive(pid: int) -> bool:
    """A process with this pid exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def stop_pids(pids: list[int] = (), grace: float = 5.0, procs: list[subprocess.Popen] = (),
              marker: str | None = None) -> list[int]:
    """SIGCONT + SIGTERM, then SIGKILL after `grace` s, each process still
    running of: the Popen objects given (our children, reaped here), and the
    pids given whose command line holds `marker` (required for pids that are
    not our children: once such a process is gone its pid may be another's).
    Returns the pids that needed SIGKILL."""
    mine = [p.pid for p in procs if p.poll() is None]
    if pids and marker is None:
        raise ValueError("stopping pids that are not our children needs a marker")
    mine += [pid for pid in pids if pid not in mine and pid_alive(pid) and marker in cmdline(pid)]
    mine = list(dict.fromkeys(mine))
    for pid in mine:
        signal_pid(pid, signal.SIGCONT)  # a stopped process cannot act on SIGTERM
        signal_pid(pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    while any(pid_alive(p) for p in mine) and time.monotonic() < deadline:
        _reap(procs)
        time.sleep(0.02)
    killed = [p for p in mine if pid_alive(p)]
    for pid in killed:
        signal_pid(pid, signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while any(pid_alive(p) for p in killed) and time.monotonic() < deadline:
        _reap(procs)
        time.sleep(0.02)
    _reap(procs)
    return killed


def _reap(procs) -> None:
    for p in procs:
        p.poll()
