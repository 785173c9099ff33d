"""The verbs of `rafting-cluster` that act on a running cluster: `status`,
`logs`, `kill`, `pause`, `resume`, `restart`, `join`, `leave`, `transfer`,
`down` and `chaos`.  Most ask the supervisor (cluster/cli_control.py) and
wait for the outcome; `status`, `logs`, `kill` and `down` also work on nodes
started by hand, by their run directory's pid and address files.
(`partition`, `isolate`, `heal`: cluster/cli_net.py.)
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import sys
import time
from pathlib import Path

from cluster import cli_net
from cluster.cli_control import CliError, Failed, _control, _no_supervisor, _node_id, _node_target
from cluster.cli_start import _finish
from cluster.launch import port_free
from cluster.pids import signal_if_ours, stop_strays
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
        _control(run, {"verb": "down"}, timeout=5.0)
    except CliError:
        os.kill(sup, signal.SIGTERM)
    deadline = time.monotonic() + SUPERVISOR_STOP_S
    while alive(sup) and time.monotonic() < deadline:
        time.sleep(0.05)
    if run.supervisor_pid() == sup:
        raise Failed(f"the supervisor of {run.path} (pid {sup}) is still running {SUPERVISOR_STOP_S:g} s after it "
                     f"was asked to stop (writing the report?); its files, nodes and network are left to it: "
                     f"run `down` again once it is done, or `kill {sup}` first")


def cmd_chaos(args) -> int:
    """Seeded random faults over a running cluster, keeping a majority of the
    voters alive; each fault reported as it turned out (cluster/outcome.py)."""
    run = RunDir.open(args.run_dir)
    if run.supervisor_pid() is None:
        raise CliError(_no_supervisor(run) + "; chaos needs a running cluster (`rafting-cluster up --detach`)")
    rng = random.Random(args.seed)
    info = _control(run, {"verb": "info"})
    members = sorted(int(n) for n, v in info["nodes"].items() if not v.get("left"))  # a node that left is gone
    down: list[int] = []
    paused: list[int] = []
    netns_run, cut = run.settings().cluster.netns, False  # --netns: real partitions too
    injected = failed = 0
    end = time.monotonic() + args.duration
    while time.monotonic() < end:
        time.sleep(rng.uniform(0.2, 1.0) / args.rate)
        if run.supervisor_pid() is None:
            raise Failed(f"the supervisor of {run.path} is gone; chaos stops after {injected} fault(s)")
        live = [n for n in members if n not in down and n not in paused]
        voters = _control(run, {"verb": "info"}).get("voters") or members  # the keeper may have changed them
        choices = ["restart"] * bool(down) + ["resume"] * bool(paused)
        if cut:  # a partition ends before anything else can cost the majority
            choices = ["heal"]
        elif may_lose_a_voter(voters, down + paused):
            choices += ["kill-leader", "kill-follower", "pause"]
            if netns_run and not down and not paused:
                choices += ["isolate-leader", "isolate-follower", "partition"]
        choices += ["transfer"]
        what = rng.choice(choices)
        if what in ("kill-leader", "kill-follower", "pause", "transfer") and \
                _control(run, {"verb": "info"}).get("leader") is None:
            print(f"chaos: {what} skipped: no leader right now", flush=True)
            continue
        injected += 1
        try:
            if what == "heal":
                done = _control(run, {"verb": "heal"})["done"]
                cut = False
            elif what.startswith("isolate"):
                done = _control(run, {"verb": "isolate", "node": what.split("-")[1]})["done"]
                cut = True
            elif what == "partition":
                group = minority_of_voters(rng, voters, live)
                done = _control(run, {"verb": "partition", "group": sorted(group)})["done"]
                cut = True
            elif what == "restart":
                node = down.pop(rng.randrange(len(down)))
                done = _control(run, {"verb": "restart", "node": node})["done"]
            elif what == "resume":
                node = paused.pop(rng.randrange(len(paused)))
                done = _control(run, {"verb": "resume", "node": node})["done"]
            elif what == "transfer":
                done = _control(run, {"verb": "transfer", "node": "next"})["done"]
            else:
                target = {"kill-leader": "leader", "kill-follower": "follower", "pause": "follower"}[what]
                verb = "pause" if what == "pause" else "kill"
                reply = _control(run, {"verb": verb, "node": target})
                done = reply["done"]
                (paused if verb == "pause" else down).append(reply["node"])
            print(f"chaos: {what}: {done}", flush=True)
        except Failed as exc:
            failed += 1
            print(f"chaos: {what} FAILED: {exc}", flush=True)
    cleanup = [("heal", [None])] if cut else []
    for verb, nodes in cleanup + [("resume", paused), ("restart", down)]:
        for node in nodes:
            try:
                request = {"verb": verb} if node is None else {"verb": verb, "node": node}
                print(f"chaos: cleanup: {_control(run, request)['done']}", flush=True)
            except Failed as exc:
                failed += 1
                print(f"chaos: cleanup {verb} {'' if node is None else node} FAILED: {exc}", flush=True)
    print(f"chaos: {injected} fault(s) injected, {failed} did not happen as asked", flush=True)
    return 1 if failed else 0


def may_lose_a_voter(voters: list[int], out: list[int]) -> bool:
    """Would a majority of the voters still be up with one more of them
    down?  chaos keeps a majority of the voters, not of the members:
    learners count towards no quorum (thesis §4.2.1), so with 5 voters
    among 30 agents a count of members let it kill 4 of the 5.  The target
    is taken for a voter (the leader is one, and "follower" names the
    lowest-numbered live follower, which the founders' voters are)."""
    up = [v for v in voters if v not in out]
    return len(up) - 1 > len(voters) // 2


def minority_of_voters(rng: random.Random, voters: list[int], live: list[int]) -> list[int]:
    """A group to cut off that holds fewer than half the voters (at least
    one), so the other side can still elect and commit -- and, if there are
    learners, some of them."""
    up = [v for v in voters if v in live]
    group = rng.sample(up, rng.randint(1, (len(voters) - 1) // 2))
    learners = [n for n in live if n not in voters]
    if learners:
        group += rng.sample(learners, rng.randint(0, len(learners) // 2))
    return sorted(group)
