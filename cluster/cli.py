"""`rafting-cluster`: start a swarm, drive it from any shell, read what it did.

    rafting-cluster up --agents 5 [--frames N | --duration S] [--detach] [--run-dir DIR]
    rafting-cluster run scenarios/F.toml [--run-dir DIR]
    rafting-cluster status [--json] [--watch] | logs [-f] [ID...]
    rafting-cluster kill ID [--signal S] | pause ID | resume ID | restart ID
    rafting-cluster join [--count K] | leave ID | transfer ID | down
    rafting-cluster plot [RUN] [--animate] | events [RUN] [--json] | check [RUN] [--json]
    rafting-cluster summary [RUN] [--json] | chaos --seed S --duration D
    rafting-cluster partition A,B [C,D,E] | isolate ID | heal
    rafting-cluster forget-lost-tail ID --yes-i-accept-losing-committed-entries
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

# The verbs live by what they do: cli_start.py (up, run), cli_live.py (status, logs, kill, ..., down: a
# running cluster, through cli_control.py), cli_read.py (plot, events, check, summary: a run's files),
# cli_net.py (partition, isolate, heal), cli_chaos.py (chaos), cli_abstain.py (forget-lost-tail);
# cli_parser.py holds their command line.  Here: main and exit codes.
import logging  # noqa: E402

from cluster import cli_net  # noqa: E402
from cluster import scenario as scenarios  # noqa: E402
from cluster.actions import ActionError  # noqa: E402
from cluster.cli_control import CliError, Failed  # noqa: E402
from cluster.cli_parser import _supervise_parser, build_parser  # noqa: E402
from cluster.cli_start import cmd_supervise  # noqa: E402
from cluster.launch import LaunchError  # noqa: E402
from cluster.rundir import RunDirError  # noqa: E402
from rafting.settings import SettingsError  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _supervise_parser() if argv[:1] == ["_supervise"] else build_parser(__doc__)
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
