"""The verbs of `rafting-cluster` that act on a running cluster: `status`,
`logs`, `kill`, `pause`, `resume`, `restart`, `join`, `leave`, `transfer`,
and `down`.  Most ask the supervisor (cluster/cli_control.py) and wait for
the outcome; `status`, `logs`, `kill` and `down` also work on nodes started
by hand, by their run directory's pid and address files.  (`partition`,
`isolate`, `heal`: cluster/cli_net.py; `chaos`: cluster/cli_chaos.py.)
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from cluster import cli_net
from cluster.cli_control import CliError, Failed, _control, _no_supervisor, _node_id, _node_target
from cluster.cli_start import _finish
from cluster.launch import port_free
from cluster.pids import signal_if_ours
from cluster.rundir import RunDir, alive
from rafting.settings import Settings


def cmd_status(args) -> int:
    from cluster import status

    run, addresses, cluster_id, token = _status_target(args)
    running = args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None
    if not args.watch:
        if not running:
            raise Failed(_no_supervisor(run))
        bound = _bound(args, addresses)
        rows = status.snapshot(run, addresses, cluster_id, token, bound)
        print(status.dumps(rows) if args.json else status.table(rows, bound))
        return 0
    tty = sys.stdout.isatty()
    while True:
        if not (args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None):
            print(_no_supervisor(run), flush=True)
            return 1
        if run is not None and not run.hand_started:
            addresses = _addresses(run, run.settings())  # joins add nodes
        bound = _bound(args, addresses)
        rows = status.snapshot(run, addresses, cluster_id, token, bound)
        text = status.dumps(rows) if args.json else status.table(rows, bound)
        stamp = time.strftime("%H:%M:%S")
        head = f"every {args.interval:g} s: rafting-cluster status --run-dir {run.path}    {stamp}"
        # In place on a terminal (like watch / kubectl get -w); one block after another in a file.
        print(("\x1b[H\x1b[2J" if tty else "") + head + "\n" + text + ("" if tty else "\n"), flush=True)
        time.sleep(args.interval)


def _bound(args, addresses: dict) -> float:
    from cluster import status

    return args.bound if args.bound is not None else status.bound_for(len(addresses))


def _addresses(run: RunDir, settings: Settings) -> dict[int, tuple[str, int]]:
    return {n: run.address(n) for n in run.node_ids()}


def _status_target(args):
    """(run, {id: address}, cluster id, token) from the run directory, from --peers/--token-file, or from a
    deployment's cluster file (--cluster)."""
    from rafting.node_cli import parse_peers

    if args.cluster is not None:  # a deployment: the nodes its cluster file names, no run directory
        view = cli_net.FileView(args.cluster, args.token_file)
        addresses = {n: view.address(n) for n in view.node_ids()}
        return RunDir(Path(".").resolve() / "-"), addresses, view.settings().cluster.cluster_id, view.token()
    if args.peers is not None:
        try:
            addresses = parse_peers(args.peers)
        except argparse.ArgumentTypeError as exc:
            raise CliError(str(exc)) from None
        run = RunDir.open(args.run_dir) if args.run_dir is not None else RunDir(Path(".").resolve() / "-")
        settings = run.settings() if args.run_dir is not None else Settings()
    else:
        run = RunDir.open(args.run_dir)
        settings = run.settings()
        addresses = _addresses(run, settings)
        if not addresses:
            raise CliError(f"no nodes in {run.path}")
    if args.token_file is not None:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            raise CliError(f"cannot read the token file: {exc}") from None
    else:
        token = run.token()
    return run, addresses, settings.cluster.cluster_id, token


def cmd_logs(args) -> int:
    from cluster import logs

    run = RunDir.open(args.run_dir)
    for i in args.ids:
        if i != "supervisor":
            _node_id(run, i)
    try:
        return logs.logs(run, args.ids, follow=args.follow)
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from None


def cmd_kill(args) -> int:
    run = RunDir.open(args.run_dir)
    target = _node_target(run, args.id)
    if run.supervisor_pid() is not None:
        print(_control(run, {"verb": "kill", "node": target, "signal": args.signal})["done"])
        return 0
    if not run.hand_started:
        raise Failed(_no_supervisor(run))
    node_id = _node_id(run, args.id)  # nodes started by hand: no supervisor knows who leads
    pid = run.node_pid(node_id)  # None for a stale pid file naming someone else's process
    if pid is None or not signal_if_ours(pid, getattr(signal, f"SIG{args.signal}"), run.path, f"node {node_id}"):
        raise Failed(f"node {node_id} is not running (no live pid of this run in {run.node_dir(node_id)})")
    print(f"sent SIG{args.signal} to node {node_id} (pid {pid})")
    return 0


def _simple(verb: str):
    def command(args) -> int:
        run = RunDir.open(args.run_dir)
        request = {"verb": verb}
        if hasattr(args, "id"):
            request["node"] = _node_target(run, args.id)
        if hasattr(args, "count"):
            request["count"] = args.count
        print(_control(run, request)["done"])
        return 0

    return command


def cmd_down(args) -> int:
    run = RunDir.open(args.run_dir)
    sup = run.supervisor_pid()
    finished_by_supervisor = sup is not None
    if sup is not None:
        try:
            _control(run, {"verb": "down"}, timeout=5.0)
        except CliError:
            os.kill(sup, signal.SIGTERM)
        deadline = time.monotonic() + 30  # it writes the report before it exits
        while alive(sup) and time.monotonic() < deadline:
            time.sleep(0.05)
    # Whatever is left (a supervisor killed with SIGKILL, say): stop it by pid.
    # Only pids that are this run's nodes (cluster/pids.py): a stale pid file
    # may name a reused pid, and that process is not ours to stop.
    left = [(n, pid) for n in run.node_ids() if (pid := run.node_pid(n)) is not None]
    for node_id, pid in left:
        signal_if_ours(pid, signal.SIGCONT, run.path, f"node {node_id}")
        signal_if_ours(pid, signal.SIGTERM, run.path, f"node {node_id}")
    deadline = time.monotonic() + 5
    while any(run.node_pid(n) == pid for n, pid in left) and time.monotonic() < deadline:
        time.sleep(0.05)
    for node_id, pid in left:
        if run.node_pid(node_id) == pid:
            signal_if_ours(pid, signal.SIGKILL, run.path, f"node {node_id}")
    stale = [p for p in (run.control_socket, run.supervisor_pid_file) if p.exists()]
    for path in stale:  # left by a supervisor that died without cleaning up
        path.unlink(missing_ok=True)
    report_note = ""
    if not run.hand_started and (stale or not run.summary_file.exists()) and not finished_by_supervisor:
        _finish(run, quiet=True)  # the supervisor could not: finish the report from what the nodes wrote
        report_note = "; the supervisor was gone: report written from the nodes' files"
    settings = run.settings()
    if settings.cluster.netns:  # what a SIGKILLed supervisor's reaper did not get to
        problems = cli_net.down(run)
        print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped"
              + (f"; network left behind: {'; '.join(problems)}" if problems else "; no namespace or link left"))
        return 1 if problems else 0
    busy = [p for p in (settings.cluster.base_port + n for n in run.node_ids())
            if not port_free(settings.cluster.host, p)]
    finishing = sup is not None and alive(sup)  # past the deadline: not down yet, so not a success
    print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped" + report_note
          + (f"; removed {', '.join(p.name for p in stale)}" if stale else "")
          + (f"; ports still busy: {busy}" if busy else "")
          + (f"; the supervisor (pid {sup}) is still running, writing the report: "
             f"it exits when done (`kill {sup}` to stop it)" if finishing else ""))
    return 1 if busy or finishing else 0
