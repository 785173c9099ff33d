"""The rows of `status --json` as the supervisor knows them, without asking
any node: from each node's process and its last polled status (the leader's
about once a frame, the others' in turn: cluster/watch.py).  The supervisor
answers its `view` verb with them; the web view draws them."""

from __future__ import annotations

from cluster.status import FIELDS, ROW_KEYS


def row(node_id: int, address: tuple[str, int], pid: int | None, running: bool, paused: bool, left: bool,
        status: dict, stop_reason: str | None = None) -> dict:
    """One row: the keys of `status --json` (cluster/status.py), None where unknown."""
    out = dict.fromkeys(ROW_KEYS) | {"id": node_id, "address": f"{address[0]}:{address[1]}", "pid": pid}
    if left and not running:
        return out | {"alive": False, "state": "left", "why": "left the cluster"}
    if not running:
        why = "process gone" + (f": {stop_reason}" if stop_reason else "")
        return out | {"alive": False, "state": "exited", "why": why, "stopped": stop_reason}
    if paused:
        return out | {"alive": True, "state": "stopped", "why": "stopped (SIGSTOP)"}
    out |= {k: status.get(k) for k in FIELDS} | {"alive": True, "state": "leaving" if left else "running"}
    if not status:
        out["why"] = "no answer to the last poll"
    elif status.get("abstains"):
        out["why"] = f"abstains: {status['abstains']}"
    return out
