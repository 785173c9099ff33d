"""How `rafting-cluster` talks to a run's supervisor: one JSON request and
its answer over the run's control socket (cluster/supervisor/supervisor.py serves it),
why no supervisor answers, and the errors every verb raises -- `CliError`
(the user can fix it: exit 2) and `Failed` (it did not happen: exit 1).
"""

from __future__ import annotations

import json
import socket

from cluster.actions import TARGET_WORDS
from cluster.rundir import RunDir


class CliError(Exception):
    """Something the user can fix; printed as one line."""


class Failed(CliError):
    """What was asked for did not happen (exit 1).  `made` is False when the
    supervisor says nothing at all was done (cluster/actions.py NotMade)."""

    def __init__(self, message: str, made: bool = True) -> None:
        super().__init__(message)
        self.made = made


CONTROL_TIMEOUT_S = 60.0
"""Longest wait for the supervisor's answer (its own bounds are shorter: cluster/supervisor/outcome.py)."""


def ask_supervisor(run: RunDir, request: dict, timeout: float = CONTROL_TIMEOUT_S) -> dict:
    if run.supervisor_pid() is None:
        raise Failed(no_supervisor(run))
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout)
            s.connect(str(run.control_socket))
            s.sendall(json.dumps(request).encode() + b"\n")
            answer = b""
            while not answer.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                answer += chunk
    except OSError as exc:
        raise CliError(f"cannot reach the supervisor of {run.path}: {exc}") from None
    if not answer:
        raise Failed(f"the supervisor of {run.path} closed the connection without answering (is it stopping?)")
    reply = json.loads(answer)
    if "error" in reply:
        raise Failed(reply["error"], made=reply.get("made", True))
    return reply


def no_supervisor(run: RunDir) -> str:
    """Why no supervisor answers for `run`: finished, gone, or started by hand."""
    if run.hand_started:
        return f"{run.path} holds nodes started by hand: no supervisor to ask"
    pid = _stale_pid(run)
    if pid is not None or run.control_socket.exists():
        return (f"the supervisor of {run.path}{f' (pid {pid})' if pid else ''} is gone without finishing the run; "
                f"`rafting-cluster down --run-dir {run.path}` stops what is left and writes its report")
    if run.summary_file.exists():
        return (f"the run in {run.path} is finished (nothing runs; its report is written); "
                f"read it with `rafting-cluster events|check|plot|summary {run.path}`")
    return f"no supervisor is running for {run.path}"


def _stale_pid(run: RunDir) -> int | None:
    try:
        return int(run.supervisor_pid_file.read_text().strip())
    except (OSError, ValueError):
        return None


def parse_target(run: RunDir, text: str) -> int | str:
    """A node as every verb that acts on one names it: an id, or one of the
    words a scenario's actions use (cluster/actions.py), which the
    supervisor resolves when it acts."""
    return text if text in TARGET_WORDS else parse_node(run, text)


def parse_node(run: RunDir, text: str) -> int:
    try:
        node_id = int(text)
    except ValueError:
        raise CliError(f"a node is an id or one of {', '.join(TARGET_WORDS)}, not {text!r}") from None
    if node_id not in run.node_ids():
        raise CliError(f"no node {node_id} in {run.path} (nodes: {', '.join(map(str, run.node_ids())) or 'none'})")
    return node_id
