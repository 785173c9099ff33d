"""The verbs of `rafting-cluster` that start a run: `up` (in the foreground
or `--detach`ed), `run SCENARIO`, and the detached supervisor's own
`_supervise`; each ends by writing the run's report and figures (cluster/cli/finish.py).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time
from pathlib import Path

import uvloop

from cluster.cli import net as cli_net
from cluster import scenario as scenarios
from cluster.cli.control import CliError, ask_supervisor
from cluster.cli.finish import finish_run
from cluster.cli.verbs import NEW_RUN_DIR_HELP, Verbs
from cluster.ports import port_free
from cluster.supervisor.launch import LaunchError, check_ports
from cluster.record.run import Run
from cluster.rundir import RunDir
from cluster.supervisor.supervisor import Supervisor
from rafting.formation.user_law import LawError, is_user_law, load
from rafting.options import add_options, from_options
from rafting.settings import Settings, dump_toml


log = logging.getLogger("rafting-cluster")


def _prepare(settings: Settings, run_dir: Path | None, extra: dict | None = None) -> tuple[RunDir, Settings]:
    c = settings.cluster
    if is_user_law(settings.formation.law):
        try:  # here, with the PYTHONPATH the nodes will get, before any process starts
            load(settings.formation.law)
        except LawError as exc:
            raise CliError(f"{exc} (the nodes get this shell's PYTHONPATH)") from None
    if c.netns:  # before anything is written: namespaces possible, address block free
        network = cli_net.plan(settings)
    else:
        check_ports(c.host, [c.base_port + i for i in range(c.agents)])
    if c.web and not port_free("127.0.0.1", c.web):  # the web view's (on 127.0.0.1 only: cluster/web/server.py)
        raise LaunchError(f"port {c.web} on 127.0.0.1 is busy: choose another --web PORT")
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
    uvloop.run(supervisor.run())  # like the nodes: a hundred status polls a second cost half as much
    return supervisor


def _supervisor_log(run: RunDir) -> None:
    """The supervisor's own lines go to supervisor.log, stamped like the nodes'
    (so `rafting-cluster logs` can interleave them)."""
    from cluster.record import logs

    handler = logging.FileHandler(run.path / "supervisor.log")
    handler.setFormatter(logging.Formatter(logs.FORMAT))
    handler.setLevel(logging.INFO)
    for name in ("cluster", "rafting"):
        logger = logging.getLogger(name)
        logger.addHandler(handler)
        logger.setLevel(min(logger.getEffectiveLevel(), logging.INFO))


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
    finish_run(run)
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
            info = ask_supervisor(run, {"verb": "info"}, timeout=2.0)
            if info.get("leader") is not None:
                print(f"cluster up: {len(info['nodes'])} agents, leader {info['leader']}, "
                      f"supervisor pid {proc.pid}, run directory {run.path}")
                if run.web_url_file.exists():
                    print(f"web view: {run.web_url_file.read_text().strip()}")
                return 0
        except CliError:
            pass
        time.sleep(0.1)
    raise CliError(f"no leader within {DETACH_BOUND_S:g} s; see {run.path / 'supervisor.log'} (stop with `rafting-cluster down`)")


def cmd_supervise(args) -> int:
    """The detached supervisor (internal: not listed)."""
    run = RunDir.open(args.run_dir)
    supervisor = _supervise(run, run.settings(), duration=args.duration or 0.0, live=False)
    finish_run(run)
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
    finish_run(run, quiet=True)
    try:
        from cluster.record import report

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


def add_verbs(verbs: Verbs) -> None:
    up = verbs.add("up", cmd_up, "start a cluster and run it until Ctrl-C, --frames or --duration", run_dir=False)
    up.add_argument("--run-dir", type=Path, default=None, help=NEW_RUN_DIR_HELP)
    add_options(up, "rafting-cluster")
    up.add_argument("--duration", type=float, help="stop after this many seconds")
    up.add_argument("--detach", action="store_true", help="return once a leader is elected; stop with `down`")
    up.add_argument("--quiet", action="store_true", help="no live status line")

    run = verbs.add("run", cmd_run, "run a scenario file; exit non-zero if the run misses what it expects",
                    run_dir=False)
    run.add_argument("scenario", type=Path, help="a scenario file (TOML), e.g. scenarios/F.toml")
    run.add_argument("--run-dir", type=Path, default=None, help=NEW_RUN_DIR_HELP)
    run.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds (default: 120)")
    run.add_argument("--quiet", action="store_true", help="no live status line")
