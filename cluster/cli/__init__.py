"""`rafting-cluster`: start a swarm, drive it from any shell, read what it did.

    rafting-cluster up --agents 5 [--frames N | --duration S] [--detach] [--run-dir DIR]
    rafting-cluster run scenarios/F.toml [--run-dir DIR]
    rafting-cluster status [--json] [--watch] | logs [-f] [ID...]
    rafting-cluster kill ID [--signal S] | pause ID | resume ID | restart ID
    rafting-cluster join [--count K] | leave ID | transfer ID | down
    rafting-cluster plot [RUN] [--animate] | events [RUN] [--json] | check [RUN] [--json]
    rafting-cluster summary [RUN] [--json] | chaos --seed S --duration D
    rafting-cluster partition A,B [C,D,E] | isolate ID | heal
    rafting-cluster links [--delay-ms MS] [--jitter-ms MS] [--loss P] [--range M] [--pair A,B]
    rafting-cluster reshape --shape polygon|line|grid|wedge|points [--spacing D] [--heading DEG]
    rafting-cluster forget-lost-tail ID --yes-i-accept-losing-committed-entries
    rafting-cluster up --agents 5 --netns   # each agent in a network namespace (root)
    rafting-cluster up --agents 5 --web [PORT] | web [RUN] [--port P]   # the web view, live or replay

Every verb finds its cluster through a run directory: --run-dir DIR, or, for
the verbs that read a run (plot, events, check, summary, web), DIR as the first
argument; the default is runs/latest under the current directory.  Verbs
that ask the supervisor to act wait for the outcome (within a bound) and
exit 0 only when it happened; errors are one line on stderr and a non-zero
exit (1: it did not happen, 2: the command line or the run directory is
wrong, 130: interrupted by Ctrl-C).
"""

from __future__ import annotations

import logging
import signal
import sys

from cluster.cli.registry import build_parser, supervise_parser

# The verbs live in groups by what they do (cluster/cli/registry.py says which): start.py (up, run),
# live.py (status, logs, kill, ..., reshape, down: a running cluster, through control.py), read.py (plot,
# events, check, summary: a run's files), net.py (partition, isolate, heal), links.py, chaos.py,
# abstain.py (forget-lost-tail), web.py.  Here: main and exit codes.

USER_ERRORS = (  # what the user can fix (exit 2), by module: only a module that was loaded can have raised
    ("cluster.cli.control", "CliError"), ("cluster.rundir", "RunDirError"),
    ("cluster.supervisor.launch", "LaunchError"), ("rafting.settings", "SettingsError"),
    ("cluster.actions", "ActionError"), ("cluster.scenario", "ScenarioError"),
    ("cluster.supervisor.netns", "NetnsError"),
)


def user_errors() -> tuple[type[BaseException], ...]:
    return tuple(getattr(sys.modules[module], name) for module, name in USER_ERRORS if module in sys.modules)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # Ctrl-C while a verb's modules load (slow on a busy machine) exits 130 too, without a traceback.
    signal.signal(signal.SIGINT, lambda *_: sys.exit(130))
    parser = supervise_parser() if argv[:1] == ["_supervise"] else build_parser(__doc__ or "", argv)
    args = parser.parse_args(argv[1:] if argv[:1] == ["_supervise"] else argv)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # from here on, Ctrl-C is KeyboardInterrupt
    if getattr(args, "func", None) is None:  # a bare `rafting-cluster`
        parser.print_help()
        return 0
    if argv[:1] != ["_supervise"]:  # the detached supervisor logs to supervisor.log alone
        logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    from cluster.cli.control import Failed

    try:
        return args.func(args)
    except Failed as exc:
        print(f"rafting-cluster: {exc}", file=sys.stderr)
        return 1
    except user_errors() as exc:
        print(f"rafting-cluster: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `... | head`
        return 0
