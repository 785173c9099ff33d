"""The supervisor's control socket (cluster/supervisor.py), asked from an
asyncio loop: one JSON request, one JSON answer -- what `rafting-cluster`'s
verbs send (cluster/cli_control.py), so an action from the page is the very
request of the CLI verb, handled by the same code.

`answer_status` turns an answer into the HTTP status the page and the API's
clients read, the CLI's exit codes in other words:

    200  done                                   (exit 0)
    409  refused, nothing done ("made": false)  (exit 1)
    502  tried and it did not turn out           (exit 1)
    400  the request itself is wrong            (exit 2)
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

ASK_TIMEOUT_S = 60.0
"""Longest wait for an answer (the CLI's bound: an action waits for its outcome)."""


class NoSupervisor(ConnectionError):
    """Nobody answers on the control socket."""


async def ask(socket_path: Path, request: dict, timeout: float = ASK_TIMEOUT_S) -> dict:
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(str(socket_path)), timeout)
    except (OSError, asyncio.TimeoutError) as exc:
        raise NoSupervisor(f"no supervisor answers on {socket_path}: {exc}") from None
    try:
        writer.write(json.dumps(request).encode() + b"\n")
        line = await asyncio.wait_for(reader.readline(), timeout)
    except (OSError, asyncio.TimeoutError) as exc:
        raise NoSupervisor(f"the supervisor did not answer: {exc}") from None
    finally:
        writer.close()
    if not line:
        raise NoSupervisor("the supervisor closed the connection without answering (is it stopping?)")
    return json.loads(line)


def answer_status(answer: dict) -> int:
    if "error" not in answer:
        return 200
    return 409 if answer.get("made") is False else 502
