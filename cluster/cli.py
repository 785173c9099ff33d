"""`rafting-cluster`: start a swarm, drive it from any shell, read what it did.

    rafting-cluster up --agents 5 [--frames N | --duration S] [--detach] [--run-dir DIR]
    rafting-cluster run scenarios/F.toml [--run-dir DIR]
    rafting-cluster status [--json] [--watch] | logs [-f] [ID...]
    rafting-cluster kill ID [--signal S] | pause ID | resume ID | restart ID
    rafting-cluster join [--count K] | leave ID | transfer ID | down
    rafting-cluster plot [RUN] [--animate] | events [RUN] [--json] | check [RUN] [--json]
    rafting-cluster summary [RUN] [--json] | chaos --seed S --duration D
    rafting-cluster partition A,B [C,D,E] | isolate ID | heal
    rafting-cluster up --agents 5 --netns   # each agent in a network namespace (root)

Every verb finds its cluster through a run directory: --run-dir DIR, or, for
the verbs that read a run (plot, events, check, summary), DIR as the first
argument; the default is runs/latest under the current directory.  Verbs
that ask the supervisor to act wait for the outcome (within a bound) and
exit 0 only when it happened; errors are one line on stderr and a non-zero
exit (1: it did not happen, 2: the command line or the run directory is
wrong, 130: interrupted by Ctrl-C).
"""

from __future__ import annotations

import signal
import sys

# Ctrl-C while the modules below load (slow on a busy machine) exits 130 too, without a traceback.
if __name__ == "__main__" or sys.argv[0].endswith("rafting-cluster"):
    signal.signal(signal.SIGINT, lambda *_: sys.exit(130))

import argparse  # noqa: E402
import asyncio  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import os  # noqa: E402
import random  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from cluster import cli_net  # noqa: E402
from cluster import scenario as scenarios  # noqa: E402
from cluster.actions import SIGNALS, ActionError  # noqa: E402
from cluster.launch import LaunchError, check_ports, port_free  # noqa: E402
from cluster.pids import signal_if_ours  # noqa: E402
from cluster.run import Run  # noqa: E402
from cluster.rundir import RunDir, RunDirError, alive  # noqa: E402
from cluster.supervisor import Supervisor  # noqa: E402
from rafting.settings import Settings, SettingsError, add_options, dump_toml, from_options  # noqa: E402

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
    _supervisor_log(run)
    supervisor = Supervisor(run, settings, list(actions), duration=duration, live=live)
    asyncio.run(supervisor.run())
    return supervisor


def _supervisor_log(run: RunDir) -> None:
    """The supervisor's own lines go to supervisor.log, stamped like the nodes'
    (so `rafting-cluster logs` can interleave them)."""
    from cluster import logs

    handler = logging.FileHandler(run.path / "supervisor.log")
    handler.setFormatter(logging.Formatter(logs.FORMAT))
    handler.setLevel(logging.INFO)
    for name in ("cluster", "rafting"):
        logger = logging.getLogger(name)
        logger.addHandler(handler)
        logger.setLevel(min(logger.getEffectiveLevel(), logging.INFO))


def _finish(run: RunDir, quiet: bool = False) -> dict:
    """Merge the nodes' files into the run's, summarize, draw."""
    run = Run.of(run)  # read once, for all of them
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
            print("summary: " + _summary_line(summary))
    return summary


def _summary_line(summary: dict) -> str:
    """converged at frame 38 (max error 0.0012), 61 frames, 1 election -- no Python None in sight."""
    if summary.get("converged"):
        conv = f"converged at frame {summary.get('frame_of_convergence')}"
    else:
        err = summary.get("final_max_error")
        conv = "not converged" + (f" (max error {err:.3g})" if isinstance(err, (int, float)) else "")
    n = summary.get("elections", 0)
    return f"{conv}, {summary.get('frames', 0)} frames, {n} election{'' if n == 1 else 's'}"


def _warn_small(settings: Settings) -> None:
    n = settings.cluster.agents
    if n <= 2:
        print(f"rafting-cluster: warning: {n} agent{'s' if n > 1 else ''} cannot survive a fault: Raft needs a "
              f"majority ({n // 2 + 1} of {n}) up, so losing any node stops the cluster; "
              f"3 agents survive one fault", file=sys.stderr)


def cmd_up(args) -> int:
    settings = from_options(args).validate()
    _warn_small(settings)
    run, settings = _prepare(settings, args.run_dir)
    if args.detach:
        return _detach(run, args)
    supervisor = _supervise(run, settings, duration=args.duration or 0.0, live=not args.quiet)
    _finish(run)
    return _exit_code(supervisor)


def _exit_code(supervisor: Supervisor) -> int:
    if supervisor.signalled == signal.SIGINT:
        return 130  # Ctrl-C: stopped, report written, but not what was asked for
    return 1 if supervisor.errors else 0


DETACH_BOUND_S = 60.0
"""How long `up --detach` waits for a leader (a busy machine starts Python slowly)."""


def _detach(run: RunDir, args) -> int:
    cmd = [sys.executable, "-m", "cluster.cli", "_supervise", "--run-dir", str(run.path)]
    if args.duration:
        cmd += ["--duration", str(args.duration)]
    with open(run.path / "supervisor.log", "ab") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + DETACH_BOUND_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CliError(f"the supervisor exited with status {proc.returncode}; see {run.path / 'supervisor.log'}")
        try:
            info = _control(run, {"verb": "info"}, timeout=2.0)
            if info.get("leader") is not None:
                print(f"cluster up: {len(info['nodes'])} agents, leader {info['leader']}, "
                      f"supervisor pid {proc.pid}, run directory {run.path}")
                return 0
        except CliError:
            pass
        time.sleep(0.1)
    raise CliError(f"no leader within {DETACH_BOUND_S:g} s; see {run.path / 'supervisor.log'} (stop with `rafting-cluster down`)")


def cmd_supervise(args) -> int:
    """The detached supervisor (internal: not listed)."""
    run = RunDir.open(args.run_dir)
    supervisor = _supervise(run, run.settings(), duration=args.duration or 0.0, live=False)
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
    run = Run.of(run)  # read once: merged, summarized, drawn, tabled and judged
    _finish(run, quiet=True)
    try:
        from cluster import report

        print(report.events_table(run))
    except Exception as exc:
        log.error("printing the event table failed: %s", exc)
    if supervisor.signalled == signal.SIGINT:
        print(f"scenario {scn.name}: interrupted; run directory {run.path}")
        return 130
    results = scenarios.judge(scn, run)
    results += [(False, error) for error in supervisor.errors]
    for ok, line in results:
        print(f"  {'ok  ' if ok else 'FAIL'} {line}")
    failed = sum(1 for ok, _ in results if not ok)
    print(f"scenario {scn.name}: {'passed' if not failed else f'{failed} expectation(s) failed'} "
          f"in {wall:.1f} s; run directory {run.path}")
    return 1 if failed else 0


# --- acting on a running cluster ---------------------------------------------------------------


class Failed(CliError):
    """What was asked for did not happen (exit 1)."""


CONTROL_TIMEOUT_S = 60.0
"""Longest wait for the supervisor's answer (its own bounds are shorter: cluster/outcome.py)."""


def _control(run: RunDir, request: dict, timeout: float = CONTROL_TIMEOUT_S) -> dict:
    if run.supervisor_pid() is None:
        raise Failed(_no_supervisor(run))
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
        raise Failed(reply["error"])
    return reply


def _no_supervisor(run: RunDir) -> str:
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


def _node_id(run: RunDir, text: str) -> int:
    try:
        node_id = int(text)
    except ValueError:
        raise CliError(f"node id must be a number, got {text!r}") from None
    if node_id not in run.node_ids():
        raise CliError(f"no node {node_id} in {run.path} (nodes: {', '.join(map(str, run.node_ids())) or 'none'})")
    return node_id


def cmd_status(args) -> int:
    from cluster import status

    run, addresses, cluster_id, token = _status_target(args)
    running = args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None
    if not args.watch:
        if not running:
            raise Failed(_no_supervisor(run))
        rows = status.snapshot(run, addresses, cluster_id, token, args.bound)
        print(status.dumps(rows) if args.json else status.table(rows, args.bound))
        return 0
    tty = sys.stdout.isatty()
    while True:
        if not (args.peers is not None or args.cluster is not None or run.hand_started or run.supervisor_pid() is not None):
            print(_no_supervisor(run), flush=True)
            return 1
        if run is not None and not run.hand_started:
            addresses = _addresses(run, run.settings())  # joins add nodes
        rows = status.snapshot(run, addresses, cluster_id, token, args.bound)
        text = status.dumps(rows) if args.json else status.table(rows, args.bound)
        stamp = time.strftime("%H:%M:%S")
        head = f"every {args.interval:g} s: rafting-cluster status --run-dir {run.path}    {stamp}"
        # In place on a terminal (like watch / kubectl get -w); one block after another in a file.
        print(("\x1b[H\x1b[2J" if tty else "") + head + "\n" + text + ("" if tty else "\n"), flush=True)
        time.sleep(args.interval)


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
    node_id = _node_id(run, args.id)
    if run.supervisor_pid() is not None:
        print(_control(run, {"verb": "kill", "node": node_id, "signal": args.signal})["done"])
        return 0
    if not run.hand_started:
        raise Failed(_no_supervisor(run))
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
            request["node"] = _node_id(run, args.id)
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
    print(f"cluster down ({run.path}); {len(left)} stray node(s) stopped" + report_note
          + (f"; removed {', '.join(p.name for p in stale)}" if stale else "")
          + (f"; ports still busy: {busy}" if busy else ""))
    return 1 if busy else 0


# --- reading a run --------------------------------------------------------------------------------


def _reader_run(args) -> RunDir:
    """The run of a reading verb: its positional RUN or --run-dir (not two different ones)."""
    if args.run is not None and args.run_dir is not None and Path(args.run).resolve() != Path(args.run_dir).resolve():
        raise CliError(f"two run directories given: {args.run} and --run-dir {args.run_dir}")
    return Run.load(args.run if args.run is not None else args.run_dir)


def cmd_plot(args) -> int:
    from cluster import plots

    run = _reader_run(args)
    written = plots.draw_all(run) or []
    if not written:
        raise Failed(f"{run.path} has no frames to plot yet")
    if args.animate:
        from cluster import animate

        written += animate.write(run)
    for path in written:
        print(path)
    return 0


def cmd_events(args) -> int:
    from cluster import report

    run = _reader_run(args)
    events = report.merge_events(run)
    if args.json:
        origin = events[0].wall_time if events else 0.0
        rows = [dict(zip(report.EVENT_FIELDS, e.row(origin))) for e in events
                if args.all or e.type not in report.ROUTINE_TYPES]
        print(json.dumps([_typed(r) for r in rows], indent=1))
    else:
        print(report.events_table(run, latex=args.latex, everything=args.all), end="")
    return 0


def _typed(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if v == "":
            out[k] = None
        elif k in ("time_s", "wall_time"):
            out[k] = float(v)
        elif k in ("frame", "node", "term"):
            out[k] = int(v)
        else:
            out[k] = v
    return out


def cmd_check(args) -> int:
    from cluster import check

    run = _reader_run(args)
    verdicts = check.check(run)
    if args.json:
        print(json.dumps(check.as_json(run, verdicts), indent=1))
    else:
        print(check.format_verdict(verdicts), end="")
    return 0 if check.passed(verdicts) else 1


def cmd_summary(args) -> int:
    from cluster import report

    run = _reader_run(args)
    data = report.summary(run, write=False) if not run.summary_file.exists() else json.loads(run.summary_file.read_text())
    if args.json:
        print(json.dumps(report.finite(data), indent=1))
        return 0
    print(f"run {data.get('run')}: {_summary_line(data)}")
    for key in ("agents", "polygon_order", "final_max_error", "failover_median_s", "commit_latency_ms",
                "frames_per_second", "disagreements"):
        value = data.get(key)
        if isinstance(value, dict):
            value = ", ".join(f"{k} {_fmt(v)}" for k, v in value.items() if not isinstance(v, dict)) or "-"
        print(f"  {key:<20} {_fmt(value)}")
    return 0


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def cmd_chaos(args) -> int:
    """Seeded random faults over a running cluster, keeping a majority alive;
    each fault reported as it turned out (cluster/outcome.py)."""
    run = RunDir.open(args.run_dir)
    if run.supervisor_pid() is None:
        raise CliError(_no_supervisor(run) + "; chaos needs a running cluster (`rafting-cluster up --detach`)")
    rng = random.Random(args.seed)
    info = _control(run, {"verb": "info"})
    members = sorted(int(n) for n, v in info["nodes"].items() if not v.get("left"))  # a node that left is gone
    agents = len(members)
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
        choices = ["restart"] * bool(down) + ["resume"] * bool(paused)
        if cut:  # a partition ends before anything else can cost the majority
            choices = ["heal"]
        elif len(live) - 1 > agents // 2:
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


# --- the parser -------------------------------------------------------------------------------------


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("rafting")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


RUN_DIR_HELP = "the run directory (default: runs/latest)"


def build_parser() -> argparse.ArgumentParser:
    summary, _, rest = __doc__.partition("\n\n")
    parser = argparse.ArgumentParser(prog="rafting-cluster", description=summary.replace("`", "").strip(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=rest)
    parser.add_argument("--log-level", default="WARNING", help="logging level (default: WARNING)")
    parser.add_argument("--version", action="version", version=f"rafting-cluster {_version()}")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB")

    def verb(name: str, func, help_text: str, run_dir: bool = True) -> argparse.ArgumentParser:
        p = verbs.add_parser(name, description=help_text, help=help_text)
        p.set_defaults(func=func)
        if run_dir:
            p.add_argument("--run-dir", type=Path, default=None, help=RUN_DIR_HELP)
        return p

    def node_arg(p: argparse.ArgumentParser, what: str) -> argparse.ArgumentParser:
        p.add_argument("id", help=f"the id of the node {what} (as `status` lists them)")
        return p

    up = verb("up", cmd_up, "start a cluster and run it until Ctrl-C, --frames or --duration", run_dir=False)
    up.add_argument("--run-dir", type=Path, default=None,
                    help="a new directory for the run (default: runs/<timestamp>, with runs/latest pointing at it)")
    add_options(up)
    up.add_argument("--duration", type=float, help="stop after this many seconds")
    up.add_argument("--detach", action="store_true", help="return once a leader is elected; stop with `down`")
    up.add_argument("--quiet", action="store_true", help="no live status line")

    run = verb("run", cmd_run, "run a scenario file; exit non-zero if the run misses what it expects", run_dir=False)
    run.add_argument("scenario", type=Path, help="a scenario file (TOML), e.g. scenarios/F.toml")
    run.add_argument("--run-dir", type=Path, default=None,
                     help="a new directory for the run (default: runs/<timestamp>, with runs/latest pointing at it)")
    run.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds (default: 120)")
    run.add_argument("--quiet", action="store_true", help="no live status line")

    from cluster.status import BOUND_S

    status = verb("status", cmd_status, "each node's address, pid, state, role, term, leader, commit, applied, "
                                        "frame, and why it does not answer")
    status.add_argument("--json", action="store_true", help="print a JSON list, one object per node")
    status.add_argument("--watch", action="store_true", help="refresh every --interval seconds until Ctrl-C")
    status.add_argument("--interval", type=float, default=1.0, help="seconds between refreshes (default: 1)")
    status.add_argument("--bound", type=float, default=BOUND_S,
                        help=f"seconds to wait for each node, all asked at once (default: {BOUND_S:g})")
    status.add_argument("--peers", metavar="ID=HOST:PORT,...",
                        help="ask these nodes (e.g. started by hand) instead of the run directory's")
    status.add_argument("--token-file", type=Path, help="the cluster token (default: the run directory's token, "
                        "else $RAFTING_TOKEN with --cluster)")
    status.add_argument("--cluster", metavar="FILE", help="a deployment's cluster file: ask the nodes it names "
                        "(instead of a run directory)")

    logs = verb("logs", cmd_logs, "the nodes' and the supervisor's logs, interleaved by time")
    logs.add_argument("ids", nargs="*", metavar="ID", help="only these nodes (or `supervisor`); default: all")
    logs.add_argument("-f", "--follow", action="store_true", help="keep printing new lines until the run ends")

    kill = node_arg(verb("kill", cmd_kill, "send a signal to a node (default SIGKILL) and wait until it took effect"),
                    "to signal")
    kill.add_argument("--signal", default="KILL", type=str.upper, choices=SIGNALS, help="KILL, TERM, STOP, CONT or INT")
    node_arg(verb("pause", _simple("pause"), "SIGSTOP a node: it holds its port and answers nothing"), "to pause")
    node_arg(verb("resume", _simple("resume"), "SIGCONT a paused node"), "to resume")
    node_arg(verb("restart", _simple("restart"), "start a killed node again from its data directory "
                                                 "(not one that left: `join` brings a new node)"), "to restart")
    verb("join", _simple("join"), "start new agents, add them to the cluster and the formation, "
                                  "and wait until they are voters").add_argument(
        "--count", type=int, default=1, help="how many (default 1)")
    node_arg(verb("leave", _simple("leave"), "take a node out of the formation and the cluster, then stop it"),
             "that leaves")
    node_arg(verb("transfer", _simple("transfer"), "hand leadership to a node (Raft leadership transfer) "
                                                   "and wait until it leads"), "to lead")
    verb("down", cmd_down, "stop the supervisor and every node of the run (and finish its report if the "
                           "supervisor could not)")

    for name, func, text in (("plot", cmd_plot, "(re)draw the figures of a run"),
                             ("events", cmd_events, "print a run's event table, like the paper's Table III"),
                             ("check", cmd_check, "verdict on the safety and consistency of a finished run"),
                             ("summary", cmd_summary, "what a run showed: convergence, elections, failovers, "
                                                      "latency (summary.json)")):
        reader = verb(name, func, text)
        reader.add_argument("run", type=Path, nargs="?", default=None, metavar="RUN",
                            help="the run directory (or --run-dir; default: runs/latest)")
        if name == "events":
            reader.add_argument("--all", action="store_true", help="also the routine rows (start, stop, first-append)")
            reader.add_argument("--latex", action="store_true", help="print a LaTeX table")
        if name in ("events", "check", "summary"):
            reader.add_argument("--json", action="store_true", help="print JSON")
        if name == "plot":
            reader.add_argument("--animate", action="store_true",
                                help="also figures/formation.gif (and .mp4 where ffmpeg is installed)")

    cli_net.add_verbs(verb, _control, _node_id)

    chaos = verb("chaos", cmd_chaos, "seeded random kills, pauses, restarts and transfers over a running cluster "
                 "(and partitions in a --netns run)")
    chaos.add_argument("--seed", type=int, required=True, help="the seed of the fault schedule")
    chaos.add_argument("--duration", type=float, required=True, help="seconds")
    chaos.add_argument("--rate", type=float, default=1.0, help="faults per second, roughly (default 1)")
    return parser


def _supervise_parser() -> argparse.ArgumentParser:
    """The detached supervisor's command line (internal; never listed)."""
    p = argparse.ArgumentParser(prog="rafting-cluster _supervise")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--duration", type=float)
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=cmd_supervise)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _supervise_parser() if argv[:1] == ["_supervise"] else build_parser()
    try:
        args = parser.parse_args(argv[1:] if argv[:1] == ["_supervise"] else argv)
    except KeyboardInterrupt:
        return 130
    signal.signal(signal.SIGINT, signal.default_int_handler)  # from here on, Ctrl-C is KeyboardInterrupt
    if getattr(args, "func", None) is None:  # a bare `rafting-cluster`
        parser.print_help()
        return 0
    if args.func is not cmd_supervise:  # the detached supervisor logs to supervisor.log alone
        logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except Failed as exc:
        print(f"rafting-cluster: {exc}", file=sys.stderr)
        return 1
    except (CliError, RunDirError, LaunchError, SettingsError, ActionError, scenarios.ScenarioError,
            cli_net.NetnsError) as exc:
        print(f"rafting-cluster: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `... | head`
        return 0


if __name__ == "__main__":
    sys.exit(main())
