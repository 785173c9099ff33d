"""The verbs of `rafting-cluster` that act on a running cluster: `status`,
`logs`, `kill`, `pause`, `resume`, `restart`, `join`, `leave`, `transfer`,
`reshape` and `down`.  Most ask the supervisor (cluster/cli/control.py) and wait for
the outcome; `status`, `logs`, `kill` and `down` also work on nodes started
by hand, by their run directory's pid and address files.  (`partition`,
`isolate`, `heal`: cluster/cli/net.py; `chaos`: cluster/cli/chaos.py.)
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from cluster.cli.deployment import FileView
from cluster.cli.control import CliError, Failed, ask_supervisor, no_supervisor, parse_node, parse_target
from cluster.cli.verbs import Verbs
from cluster.actions import SIGNALS
from cluster.ports import port_free
from cluster.pids import signal_if_ours, stop_strays
from cluster.rundir import RunDir, alive
from rafting.settings import Settings


def cmd_status(args) -> int:
    from cluster import status

    run, addresses, cluster_id, token = _status_target(args)
    running = args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None
    if not args.watch:
        if not running:
            raise Failed(no_supervisor(run))
        bound = _bound(args, addresses)
        rows = status.snapshot(run, addresses, cluster_id, token, bound)
        print(status.dumps(rows) if args.json else status.table(rows, bound))
        return 0
    tty = sys.stdout.isatty()
    while True:
        if not (args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None):
            print(no_supervisor(run), flush=True)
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
    from rafting.addresses import parse_peers

    if args.cluster is not None:  # a deployment: the nodes its cluster file names, no run directory
        view = FileView(args.cluster, args.token_file)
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
    from cluster.record import logs

    run = RunDir.open(args.run_dir)
    for i in args.ids:
        if i != "supervisor":
            parse_node(run, i)
    try:
        return logs.logs(run, args.ids, follow=args.follow)
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from None


def cmd_kill(args) -> int:
    run = RunDir.open(args.run_dir)
    target = parse_target(run, args.id)
    if run.supervisor_pid() is not None:
        print(ask_supervisor(run, {"verb": "kill", "node": target, "signal": args.signal})["done"])
        return 0
    if not run.hand_started:
        raise Failed(no_supervisor(run))
    node_id = parse_node(run, args.id)  # nodes started by hand: no supervisor knows who leads
    pid = run.node_pid(node_id)  # None for a stale pid file naming someone else's process
    if pid is None or not signal_if_ours(pid, getattr(signal, f"SIG{args.signal}"), run.path, f"node {node_id}"):
        raise Failed(f"node {node_id} is not running (no live pid of this run in {run.node_dir(node_id)})")
    print(f"sent SIG{args.signal} to node {node_id} (pid {pid})")
    return 0


def supervisor_verb(verb: str):
    """A verb the supervisor carries out: ask it, print what it says was done."""
    def command(args) -> int:
        run = RunDir.open(args.run_dir)
        request = {"verb": verb}
        if hasattr(args, "id"):
            request["node"] = parse_target(run, args.id)
        if hasattr(args, "count"):
            request["count"] = args.count
        for key in ("shape", "spacing", "heading", "points"):  # reshape's
            if getattr(args, key, None) is not None:
                request[key] = args.shape if key == "shape" else args.points if key == "points" else getattr(args, key)
        print(ask_supervisor(run, request)["done"])
        return 0

    return command


SUPERVISOR_STOP_S = 30.0
"""How long `down` waits for the supervisor to stop (it writes the run's report first)."""


def cmd_down(args) -> int:
    run = RunDir.open(args.run_dir)
    sup = run.supervisor_pid()
    finished_by_supervisor = sup is not None
    if sup is not None:
        _stop_supervisor(run, sup)
    # Whatever is left (a supervisor killed with SIGKILL, say): stop it by pid.
    # Only pids that are this run's nodes (cluster/pids.py): a stale pid file
    # may name a reused pid, and that process is not ours to stop.
    left = stop_strays(run)
    stale = [p for p in (run.control_socket, run.supervisor_pid_file) if p.exists()]
    for path in stale:  # left by a supervisor that died without cleaning up (it is gone: see above)
        path.unlink(missing_ok=True)
    report_note = ""
    if not run.hand_started and (stale or not run.summary_file.exists()) and not finished_by_supervisor:
        from cluster.cli.finish import finish_run  # here: status needs none of a run's reading

        finish_run(run, quiet=True)  # the supervisor could not: finish the report from what the nodes wrote
        report_note = "; the supervisor was gone: report written from the nodes' files"
    settings = run.settings()
    if settings.cluster.netns:  # what a SIGKILLed supervisor's reaper did not get to
        from cluster.cli import net as cli_net

        problems = cli_net.down(run)
        print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped"
              + (f"; network left behind: {'; '.join(problems)}" if problems else "; no namespace or link left"))
        return 1 if problems else 0
    busy = [p for p in (settings.cluster.base_port + n for n in run.node_ids())
            if not port_free(settings.cluster.host, p)]
    print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped" + report_note
          + (f"; removed {', '.join(p.name for p in stale)}" if stale else "")
          + (f"; ports still busy: {busy}" if busy else ""))
    return 1 if busy else 0


def _stop_supervisor(run: RunDir, sup: int) -> None:
    """Ask the supervisor to stop and wait for it to be gone; while it lives
    the run is its own (its files, nodes and network): raise Failed, having
    touched none of them -- the same in both modes."""
    os.kill(sup, signal.SIGCONT)  # a stopped supervisor (SIGSTOP, Ctrl-Z) cannot stop, as a paused node cannot
    try:
        ask_supervisor(run, {"verb": "down"}, timeout=5.0)
    except CliError:
        os.kill(sup, signal.SIGTERM)
    deadline = time.monotonic() + SUPERVISOR_STOP_S
    while alive(sup) and time.monotonic() < deadline:
        time.sleep(0.05)
    if run.supervisor_pid() == sup:
        raise Failed(f"the supervisor of {run.path} (pid {sup}) is still running {SUPERVISOR_STOP_S:g} s after it "
                     f"was asked to stop (writing the report?); its files, nodes and network are left to it: "
                     f"run `down` again once it is done, or `kill {sup}` first")


def _point(text: str) -> list[float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers), got {text!r}") from None
    return [x, y]


def add_verbs(verbs: Verbs) -> None:
    from cluster.status import BOUND_PER_NODE_S, BOUND_S

    status = verbs.add("status", cmd_status, "each node's address, pid, state, role, term, leader, commit, applied, "
                                             "frame, and why it does not answer")
    status.add_argument("--json", action="store_true", help="print a JSON list, one object per node")
    status.add_argument("--watch", action="store_true", help="refresh every --interval seconds until Ctrl-C")
    status.add_argument("--interval", type=float, default=1.0, help="seconds between refreshes (default: 1)")
    status.add_argument("--bound", type=float, default=None,
                        help=f"seconds to wait for each node, all asked at once (default: {BOUND_S:g}, "
                             f"or {BOUND_PER_NODE_S:g} per node if more)")
    status.add_argument("--peers", metavar="ID=HOST:PORT,...",
                        help="ask these nodes (e.g. started by hand) instead of the run directory's")
    status.add_argument("--token-file", type=Path, help="the cluster token (default: the run directory's token, "
                        "else $RAFTING_TOKEN with --cluster)")
    status.add_argument("--cluster", metavar="FILE", help="a deployment's cluster file: ask the nodes it names "
                        "(instead of a run directory)")

    logs = verbs.add("logs", cmd_logs, "the nodes' and the supervisor's logs, interleaved by time")
    logs.add_argument("ids", nargs="*", metavar="ID", help="only these nodes (or `supervisor`); default: all")
    logs.add_argument("-f", "--follow", action="store_true", help="keep printing new lines until the run ends")

    kill = verbs.node_arg(verbs.add("kill", cmd_kill, "send a signal to a node (default SIGKILL) and wait until it "
                                                      "took effect"), "to signal")
    kill.add_argument("--signal", default="KILL", type=str.upper, choices=SIGNALS,
                      help="KILL, TERM, STOP, CONT or INT")
    for verb, text, what in (
            ("pause", "SIGSTOP a node: it holds its port and answers nothing", "to pause"),
            ("resume", "SIGCONT a paused node", "to resume"),
            ("restart", "start a killed node again from its data directory (not one that left: `join` brings a "
                        "new node)", "to restart")):
        verbs.node_arg(verbs.add(verb, supervisor_verb(verb), text), what)
    verbs.add("join", supervisor_verb("join"), "start new agents, add them to the cluster and the formation, "
                                               "and wait until they are voters").add_argument(
        "--count", type=int, default=1, help="how many (default 1)")
    verbs.node_arg(verbs.add("leave", supervisor_verb("leave"), "take a node out of the formation and the cluster, "
                                                                "then stop it"), "that leaves")
    verbs.node_arg(verbs.add("transfer", supervisor_verb("transfer"), "hand leadership to a node (Raft leadership "
                                                                      "transfer) and wait until it leads"), "to lead")
    reshape = verbs.add("reshape", supervisor_verb("reshape"), "change the shape of the running formation (a "
                                                               "replicated entry) and wait until it is applied")
    reshape.add_argument("--shape", required=True, help="polygon, line, grid, wedge or points")
    reshape.add_argument("--spacing", type=float, help="distance between neighbours (line, grid, wedge)")
    reshape.add_argument("--heading", type=float, help="direction of a line or wedge, in degrees")
    reshape.add_argument("--points", nargs="+", type=_point, metavar="X,Y", help="the goals of shape points")
    verbs.add("down", cmd_down, "stop the supervisor and every node of the run (and finish its report if the "
                                "supervisor could not)")
