"""The command line of `rafting-cluster`: every verb, its arguments and its
help (the program's own description is cluster/cli.py's docstring).  The
settings options of `up` are made from rafting/settings.py (rafting/options.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cluster import cli_abstain, cli_net
from cluster.actions import SIGNALS
from cluster.cli_control import _control, _node_id
from cluster.cli_chaos import cmd_chaos
from cluster.cli_live import cmd_down, cmd_kill, cmd_logs, cmd_status, _simple
from cluster.cli_read import cmd_check, cmd_events, cmd_plot, cmd_summary
from cluster.cli_start import cmd_run, cmd_supervise, cmd_up
from rafting.options import add_options


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("rafting")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


RUN_DIR_HELP = "the run directory (default: runs/latest)"


def build_parser(doc: str) -> argparse.ArgumentParser:
    """The parser; `doc` is the program's description (cluster/cli.py's docstring)."""
    summary, _, rest = doc.partition("\n\n")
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
        p.add_argument("id", help=f"the node {what}: its id (as `status` lists them), or leader, follower, "
                       "next (the voter after the leader) or last-killed")
        return p

    up = verb("up", cmd_up, "start a cluster and run it until Ctrl-C, --frames or --duration", run_dir=False)
    up.add_argument("--run-dir", type=Path, default=None,
                    help="a new directory for the run (default: runs/<timestamp>, with runs/latest pointing at it)")
    add_options(up, "rafting-cluster")
    up.add_argument("--duration", type=float, help="stop after this many seconds")
    up.add_argument("--detach", action="store_true", help="return once a leader is elected; stop with `down`")
    up.add_argument("--quiet", action="store_true", help="no live status line")

    run = verb("run", cmd_run, "run a scenario file; exit non-zero if the run misses what it expects", run_dir=False)
    run.add_argument("scenario", type=Path, help="a scenario file (TOML), e.g. scenarios/F.toml")
    run.add_argument("--run-dir", type=Path, default=None,
                     help="a new directory for the run (default: runs/<timestamp>, with runs/latest pointing at it)")
    run.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds (default: 120)")
    run.add_argument("--quiet", action="store_true", help="no live status line")

    from cluster.status import BOUND_PER_NODE_S, BOUND_S

    status = verb("status", cmd_status, "each node's address, pid, state, role, term, leader, commit, applied, "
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
    cli_abstain.add_verb(verb, node_arg)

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
