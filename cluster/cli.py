"""`rafting-cluster`: start a swarm, drive it from any shell, read what it did.

    rafting-cluster up --agents 5 [--frames N | --duration S] [--detach] [--run-dir DIR]
    rafting-cluster run scenarios/F.toml [--run-dir DIR]
    rafting-cluster status [--json] | kill ID [--signal S] | restart ID | join [--count K]
    rafting-cluster leave ID | transfer ID | down
    rafting-cluster plot RUN_DIR | events RUN_DIR | check RUN_DIR
    rafting-cluster chaos --seed S --duration D
    rafting-cluster partition A,B [C,D,E] | isolate ID | heal
    rafting-cluster up --agents 5 --netns   # each agent in a network namespace (root)

Verbs that act on a running cluster find it through its run directory
(`--run-dir`, default runs/latest) and talk to its supervisor over the
run's control socket.  Errors are one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from cluster import cli_net
from cluster import scenario as scenarios
from cluster.actions import SIGNALS, ActionError
from cluster.launch import LaunchError, check_ports, port_free
from cluster.pids import signal_if_ours
from cluster.rundir import RunDir, RunDirError, alive
from cluster.supervisor import Supervisor
from rafting.net import admin_request_sync
from rafting.settings import Settings, SettingsError, add_options, dump_toml, from_options

log = logging.getLogger("rafting-cluster")


class CliError(Exception):
    """Something the user can fix; printed as one line."""


# --- starting -------------------------------------------------------------------------------


def _prepare(settings: Settings, run_dir: Path | None, extra: dict | None = None) -> tuple[RunDir, Settings]:
    c = settings.cluster
    if c.netns:  # before anything is written: namespaces possible, address block free
        network = cli_net.plan(settings)
    else:
        check_ports(c.host, [c.base_port + i for i in range(c.agents)])
    run = RunDir.create(run_dir)
    tables = {}
    if c.netns:  # the run's cluster.toml is its cluster file too: [nodes] id = "host:port"
        settings, tables = cli_net.place(run, settings, network)
    tables = settings.to_dict() | tables | (extra or {})
    run.config_file.write_text(dump_toml(tables))
    run.write_token()
    return run, settings


def _supervise(run: RunDir, settings: Settings, actions=(), *, duration: float = 0.0, live: bool = True) -> Supervisor:
    supervisor = Supervisor(run, settings, list(actions), duration=duration, live=live)
    asyncio.run(supervisor.run())
    return supervisor


def _finish(run: RunDir, quiet: bool = False) -> dict:
    """Merge the nodes' files into the run's, summarize, draw."""
    summary: dict = {}
    try:
        from cluster import report

        summary = report.finish(run)
    except Exception as exc:  # a report must not hide the run's outcome
        log.error("writing the run's report failed: %s: %s", type(exc).__name__, exc)
    try:
        from cluster import plots

        plots.draw_all(run)
    except Exception as exc:
        log.error("drawing the figures failed: %s: %s", type(exc).__name__, exc)
    if not quiet:
        print(f"run directory: {run.path}")
        if summary:
            print("summary: " + ", ".join(f"{k}={summary[k]}" for k in
                                          ("converged", "frame_of_convergence", "frames", "elections") if k in summary))
    return summary


def cmd_up(args) -> int:
    settings = from_options(args).validate()
    run, settings = _prepare(settings, args.run_dir)
    if args.detach:
        return _detach(run, args)
    supervisor = _supervise(run, settings, duration=args.duration or 0.0, live=not args.quiet)
    _finish(run)
    return 1 if supervisor.errors else 0


def _detach(run: RunDir, args) -> int:
    cmd = [sys.executable, "-m", "cluster.cli", "_supervise", "--run-dir", str(run.path)]
    if args.duration:
        cmd += ["--duration", str(args.duration)]
    with open(run.path / "supervisor.log", "ab") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CliError(f"the supervisor exited with status {proc.returncode}; see {run.path / 'supervisor.log'}")
        try:
            info = _control(run, {"verb": "info"})
            if info.get("leader") is not None:
                print(f"cluster up: {len(info['nodes'])} agents, leader {info['leader']}, "
                      f"supervisor pid {proc.pid}, run directory {run.path}")
                return 0
        except CliError:
            pass
        time.sleep(0.1)
    raise CliError(f"no leader within 20 s; see {run.path / 'supervisor.log'} (stop with `rafting-cluster down`)")


def cmd_supervise(args) -> int:
    """The detached supervisor (internal)."""
    run = RunDir.open(args.run_dir)
    supervisor = _supervise(run, run.settings(), duration=args.duration or 0.0, live=True)
    _finish(run)
    return 1 if supervisor.errors else 0


def cmd_run(args) -> int:
    try:
        scn = scenarios.load(args.scenario)
    except scenarios.ScenarioError as exc:
        raise CliError(str(exc)) from None
    extra = {"scenario": {"name": scn.name, "file": str(args.scenario), "frames": scn.frames}}
    run, settings = _prepare(scn.settings, args.run_dir, extra)
    (run.path / "scenario.toml").write_bytes(Path(args.scenario).read_bytes())
    print(f"scenario {scn.name}: {scn.description}")
    began = time.monotonic()
    supervisor = _supervise(run, settings, scn.actions, duration=args.timeout, live=not args.quiet)
    wall = time.monotonic() - began
    _finish(run, quiet=True)
    try:
        from cluster import report

        print(report.events_table(run))
    except Exception as exc:
        log.error("printing the event table failed: %s", exc)
    results = scenarios.judge(scn, run)
    results += [(False, error) for error in supervisor.errors]
    for ok, line in results:
        print(f"  {'ok  ' if ok else 'FAIL'} {line}")
    failed = sum(1 for ok, _ in results if not ok)
    print(f"scenario {scn.name}: {'passed' if not failed else f'{failed} expectation(s) failed'} "
          f"in {wall:.1f} s; run directory {run.path}")
    return 1 if failed else 0


# --- acting on a running cluster ---------------------------------------------------------------


def _control(run: RunDir, request: dict, timeout: float = 10.0) -> dict:
    if run.supervisor_pid() is None:
        raise CliError(f"no supervisor is running for {run.path}")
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
    reply = json.loads(answer or b"{}")
    if "error" in reply:
        raise CliError(reply["error"])
    return reply


def _node_id(run: RunDir, text: str) -> int:
    try:
        node_id = int(text)
    except ValueError:
        raise CliError(f"node id must be a number, got {text!r}") from None
    if node_id not in run.node_ids():
        raise CliError(f"no node {node_id} in {run.path} (nodes: {', '.join(map(str, run.node_ids())) or 'none'})")
    return node_id


def cmd_status(args) -> int:
    remote = bool(getattr(args, "cluster", None))  # a deployment's cluster file: ask every node, pids unknown here
    run = cli_net.FileView(args.cluster, args.token_file) if remote else RunDir.open(args.run_dir)
    settings, token = run.settings(), run.token()
    rows = []
    for node_id in run.node_ids():
        pid = run.pid(node_id)
        host, port = run.address(node_id, settings)
        row = {"id": node_id, "address": f"{host}:{port}", "pid": pid, "alive": run.node_pid(node_id) is not None}
        if row["alive"] or remote:
            try:
                st = admin_request_sync((host, port), settings.cluster.cluster_id, token, {"op": "status"}, timeout=1.0)
                row |= {k: st.get(k) for k in ("role", "membership", "term", "leader", "commit", "applied", "frame",
                                               "voters", "learners", "max_error", "latency_ms")}
                if remote:
                    row |= {"pid": st.get("pid"), "alive": True}
            except Exception as exc:
                row["error"] = str(exc)
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'id':>3} {'address':<21} {'pid':>7} {'alive':<5} {'role':<13} {'member':<8} {'term':>4} {'leader':>6} "
          f"{'commit':>7} {'applied':>7} {'frame':>6}")
    for r in rows:
        print(f"{r['id']:>3} {r['address']:<21} {r['pid'] or '-':>7} {str(r['alive']).lower():<5} "
              f"{r.get('role') or '-':<13} {r.get('membership') or '-':<8} {_dash(r.get('term')):>4} "
              f"{_dash(r.get('leader')):>6} "
              f"{_dash(r.get('commit')):>7} {_dash(r.get('applied')):>7} {_dash(r.get('frame')):>6}")
    return 0


def _dash(value) -> str:
    return "-" if value is None else str(value)


def cmd_kill(args) -> int:
    run = RunDir.open(args.run_dir)
    node_id = _node_id(run, args.id)
    if run.supervisor_pid() is not None:
        print(_control(run, {"verb": "kill", "node": node_id, "signal": args.signal})["done"])
        return 0
    pid = run.node_pid(node_id)  # None for a stale pid file naming someone else's process
    if pid is None or not signal_if_ours(pid, getattr(signal, f"SIG{args.signal}"), run.path, f"node {node_id}"):
        raise CliError(f"node {node_id} is not running")
    print(f"sent SIG{args.signal} to node {node_id} (pid {pid})")
    return 0


def _simple(verb: str):
    def command(args) -> int:
        run = RunDir.open(args.run_dir)
        request = {"verb": verb}
        if hasattr(args, "id"):
            request["node"] = _node_id(run, args.id)
        if hasattr(args, "count"):
            request["count"] = args.count
        print(_control(run, request)["done"])
        return 0

    return command


def cmd_down(args) -> int:
    run = RunDir.open(args.run_dir)
    sup = run.supervisor_pid()
    if sup is not None:
        try:
            _control(run, {"verb": "down"})
        except CliError:
            os.kill(sup, signal.SIGTERM)
        deadline = time.monotonic() + 15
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
    settings = run.settings()
    if settings.cluster.netns:  # what a SIGKILLed supervisor's reaper did not get to
        problems = cli_net.down(run)
        print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped"
              + (f"; network left behind: {'; '.join(problems)}" if problems else "; no namespace or link left"))
        return 1 if problems else 0
    busy = [p for p in (settings.cluster.base_port + n for n in run.node_ids())
            if not port_free(settings.cluster.host, p)]
    print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped"
          + (f"; ports still busy: {busy}" if busy else ""))
    return 1 if busy else 0


# --- reading a run --------------------------------------------------------------------------------


def cmd_plot(args) -> int:
    from cluster import plots

    run = RunDir.open(args.run)
    for path in plots.draw_all(run) or []:
        print(path)
    return 0


def cmd_events(args) -> int:
    from cluster import report

    run = RunDir.open(args.run)
    report.merge_events(run)
    print(report.events_table(run, latex=args.latex, everything=args.all))
    return 0


def cmd_check(args) -> int:
    from cluster import check

    run = RunDir.open(args.run)
    ok, lines = check.check(run)
    print(check.format_verdict(ok, lines), end="")
    return 0 if ok else 1


def cmd_chaos(args) -> int:
    """Seeded random faults over a running cluster, keeping a majority alive."""
    run = RunDir.open(args.run_dir)
    rng = random.Random(args.seed)
    agents = len(run.node_ids())
    down: list[int] = []
    paused: list[int] = []
    netns_run, cut = run.settings().cluster.netns, False  # --netns: real partitions too
    end = time.monotonic() + args.duration
    while time.monotonic() < end:
        time.sleep(rng.uniform(0.2, 1.0) / args.rate)
        live = [n for n in run.node_ids() if n not in down and n not in paused]
        choices = ["restart"] * bool(down) + ["resume"] * bool(paused)
        if cut:  # a partition ends before anything else can cost the majority
            choices = ["heal"]
        elif len(live) - 1 > agents // 2:
            choices += ["kill-leader", "kill-follower", "pause"]
            if netns_run and not down and not paused:
                choices += ["isolate-leader", "isolate-follower", "partition"]
        choices += ["transfer"]
        what = rng.choice(choices)
        try:
            if what == "heal":
                done = _control(run, {"verb": "heal"})["done"]
                cut = False
            elif what.startswith("isolate"):
                done = _control(run, {"verb": "isolate", "node": what.split("-")[1]})["done"]
                cut = True
            elif what == "partition":
                group = rng.sample(live, rng.randint(1, (len(live) - 1) // 2))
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
            print(f"chaos: {done}", flush=True)
        except (CliError, ValueError, IndexError) as exc:
            print(f"chaos: {what} skipped: {exc}", flush=True)
    if cut:
        _control(run, {"verb": "heal"})
    for node in paused:
        _control(run, {"verb": "resume", "node": node})
    for node in down:
        _control(run, {"verb": "restart", "node": node})
    return 0


# --- the parser -------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rafting-cluster", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--log-level", default="WARNING", help="logging level (default: WARNING)")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    def verb(name: str, func, help_text: str | None, run_dir: bool = True) -> argparse.ArgumentParser:
        # A verb without help text (the detached supervisor's) is left out of the listing.
        p = verbs.add_parser(name, description=help_text, **({"help": help_text} if help_text else {}))
        p.set_defaults(func=func)
        if run_dir:
            p.add_argument("--run-dir", type=Path, default=None, help="the run directory (default: runs/latest)")
        return p

    up = verb("up", cmd_up, "start a cluster and run it until Ctrl-C, --frames or --duration")
    add_options(up)
    up.add_argument("--duration", type=float, help="stop after this many seconds")
    up.add_argument("--detach", action="store_true", help="return once a leader is elected; stop with `down`")
    up.add_argument("--quiet", action="store_true", help="no live status line")
    sup = verb("_supervise", cmd_supervise, None)
    sup.add_argument("--duration", type=float)

    run = verb("run", cmd_run, "run a scenario file; exit non-zero if the run misses what it expects")
    run.add_argument("scenario", type=Path, help="a scenario file (TOML), e.g. scenarios/F.toml")
    run.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds (default: 120)")
    run.add_argument("--quiet", action="store_true", help="no live status line")

    status = verb("status", cmd_status, "each node's address, pid, role, term, leader, commit, applied and frame")
    status.add_argument("--json", action="store_true", help="print a JSON list, one object per node")
    cli_net.add_status_options(status)

    kill = verb("kill", cmd_kill, "send a signal to a node (default SIGKILL)")
    kill.add_argument("id", help="node id")
    kill.add_argument("--signal", default="KILL", type=str.upper, choices=SIGNALS, help="KILL, TERM, STOP, CONT or INT")
    verb("restart", _simple("restart"), "start a killed node again from its data directory").add_argument("id")
    verb("join", _simple("join"), "start new agents and add them to the cluster and the formation").add_argument(
        "--count", type=int, default=1, help="how many (default 1)")
    verb("leave", _simple("leave"), "take a node out of the formation and the cluster, then stop it").add_argument("id")
    verb("transfer", _simple("transfer"), "hand leadership to a node (Raft leadership transfer)").add_argument("id")
    verb("down", cmd_down, "stop the supervisor and every node of the run")

    for name, func, text in (("plot", cmd_plot, "(re)draw the figures of a run"),
                             ("events", cmd_events, "print a run's event table, like the paper's Table III"),
                             ("check", cmd_check, "verdict on the safety and consistency of a finished run")):
        reader = verb(name, func, text, run_dir=False)
        reader.add_argument("run", type=Path, help="the run directory")
        if name == "events":
            reader.add_argument("--all", action="store_true", help="also the routine rows (start, stop, first-append)")
            reader.add_argument("--latex", action="store_true", help="print a LaTeX table")

    cli_net.add_verbs(verb, _control, _node_id)

    chaos = verb("chaos", cmd_chaos, "seeded random kills, pauses, restarts and transfers over a running cluster "
                 "(and partitions in a --netns run)")
    chaos.add_argument("--seed", type=int, required=True)
    chaos.add_argument("--duration", type=float, required=True, help="seconds")
    chaos.add_argument("--rate", type=float, default=1.0, help="faults per second, roughly (default 1)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (CliError, RunDirError, LaunchError, SettingsError, ActionError, scenarios.ScenarioError,
            cli_net.NetnsError) as exc:
        print(f"rafting-cluster: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
