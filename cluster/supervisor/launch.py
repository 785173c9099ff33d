"""Starting agent processes: the command line, the log file, the pid file.

A node is started as `python -m rafting.node_cli` with the run's
cluster.toml and token, its own data directory, and `--exit-with-parent`
naming the process that started it -- so if that process dies, even by
SIGKILL, its nodes notice within a quarter second and stop, and on Linux
the kernel kills them at once, a stopped one too (the parent-death signal,
rafting/agent/process.py): no orphans.
Each node runs in a session of its own, so a Ctrl-C in the supervisor's
terminal reaches the supervisor alone, which then stops the nodes in order.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterable, Sequence

from cluster.ports import port_free
from cluster.rundir import RunDir


class LaunchError(Exception):
    """A node cannot be started (a busy port, a missing directory...)."""


def check_ports(host: str, ports: list[int]) -> None:
    busy = [p for p in ports if not port_free(host, p)]
    if busy:
        raise LaunchError(f"port{'s' if len(busy) > 1 else ''} {', '.join(map(str, busy))} on {host} "
                          f"{'are' if len(busy) > 1 else 'is'} busy; choose another --base-port")


def node_command(run: RunDir, node_id: int, join: bool = False, parent: int | None = None,
                 address: str | None = None, extra: Sequence[str] = ()) -> list[str]:
    cmd = [sys.executable, "-m", "rafting.node_cli", "--id", str(node_id),
           "--data-dir", str(run.node_dir(node_id)), "--token-file", str(run.token_file),
           "--config", str(run.config_file), "--exit-with-parent", str(parent or os.getpid())]
    return cmd + (["--join"] if join else []) + (["--address", address] if address else []) + list(extra)


def block_option(peers: Iterable[int]) -> list[str]:
    """rafting-node's `--block` for a node started inside a partition: the
    peers whose traffic it drops from its first message (cluster/supervisor/reach.py)."""
    peers = sorted(peers)
    return ["--block", ",".join(map(str, peers))] if peers else []


def start_node(run: RunDir, node_id: int, join: bool = False, *, address: tuple[str, int] | None = None,
               prefix: list[str] = (), own_address: bool = False, zygote=None,
               extra: Sequence[str] = ()) -> subprocess.Popen:
    """Start node `node_id`: forked by `zygote` (cluster/supervisor/zygote.py) when one
    is given and nothing has to run before it, else a fresh interpreter;
    `prefix` runs it elsewhere (`ip netns exec NS`), `address` is where it
    listens (recorded in nodes/<id>/address for the CLI), and `own_address`
    hands it that address on its command line (a node that is not in the
    cluster file); `extra` are more options of rafting-node (a test's
    --forget-lost-tail, say).  Either way its pid goes to nodes/<id>/pid."""
    node_dir = run.node_dir(node_id)
    node_dir.mkdir(parents=True, exist_ok=True)
    text = f"{address[0]}:{address[1]}" if address else None
    if text:
        (node_dir / "address").write_text(text + "\n")
    own = text if own_address else None
    if zygote is not None and not prefix:
        # Without "python -m rafting.node_cli": the zygote is that already.
        argv = node_command(run, node_id, join, parent=zygote.pid, address=own, extra=extra)[3:]
        proc = zygote.spawn(argv, node_dir / "node.log")
        (node_dir / "pid").write_text(f"{proc.pid}\n")
        return proc
    cmd = [*prefix, *node_command(run, node_id, join, address=own, extra=extra)]
    with open(node_dir / "node.log", "ab") as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    (node_dir / "pid").write_text(f"{proc.pid}\n")
    return proc
