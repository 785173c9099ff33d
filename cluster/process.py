"""What the kernel says about a process: running, stopped (SIGSTOP), a zombie, or gone.

`rafting-cluster status` and the supervisor's replies use it to say why a node
does not answer: a SIGSTOPped process still holds its port and accepts TCP
connections (the kernel does that), but never answers, so only /proc tells it
apart from a slow one.  `send_signal` is how the supervisor signals its nodes.
"""

from __future__ import annotations

import os

RUNNING, STOPPED, ZOMBIE, GONE = "running", "stopped", "zombie", "gone"


def state(pid: int | None) -> str:
    """RUNNING, STOPPED (SIGSTOP or traced), ZOMBIE or GONE."""
    if not pid:
        return GONE
    try:
        with open(f"/proc/{pid}/stat") as f:
            code = f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return GONE
        except PermissionError:
            return RUNNING
        return RUNNING  # no /proc here: alive is all we know
    if code in ("T", "t"):
        return STOPPED
    if code in ("Z", "X"):
        return ZOMBIE
    return RUNNING


def send_signal(proc, sig: int) -> None:
    """Signal a node this supervisor started.  Through its Popen, never a
    bare pid: Popen signals only a child not yet reaped, and only a reaped
    child's pid can be reused by another process (cluster/pids.py)."""
    try:
        proc.send_signal(sig)
    except ProcessLookupError:
        pass
