"""`rafting-cluster links`: change the radio-like links of a running cluster

    rafting-cluster links --delay-ms 50 --loss 0.1 [--pair 0,3]

from now on, for every link or for one pair's (rafting/net/link_model.py).
The supervisor keeps the table in force, records the change as a `links`
row of events.csv and hands the whole table to every node
(cluster/supervisor/links.py).  The options are the [links] table's own, with
its help texts (rafting/settings.py): the settings live once.
"""

from __future__ import annotations

from cluster.cli.control import CliError, ask_supervisor, parse_node
from cluster.cli.verbs import Verbs
from cluster.rundir import RunDir
from rafting.net.link_model import LINK_KEYS, LinkSettings
from rafting.options import field_help, option_name


def cmd_links(args) -> int:
    run = RunDir.open(args.run_dir)
    request: dict = {"verb": "links"}
    for key in LINK_KEYS:
        value = getattr(args, key)
        if value is not None:
            request[key] = value
    if len(request) == 1:
        raise CliError(f"links: say what to change: {', '.join(option_name(k) for k in LINK_KEYS)}")
    if args.pair is not None:
        try:
            request["pair"] = [parse_node(run, text) for text in args.pair.split(",")]
        except CliError as exc:
            raise CliError(f"--pair {args.pair}: {exc}") from None
        if len(request["pair"]) != 2:
            raise CliError(f"--pair takes two node ids separated by a comma, e.g. 0,3; got {args.pair!r}")
    print(ask_supervisor(run, request)["done"])
    return 0


def add_verbs(verbs: Verbs) -> None:
    p = verbs.add("links", cmd_links, "change the links' delay, jitter, loss or radio range from now on, for "
                  "every link or one pair (replicated nowhere: the network's, not the swarm's)")
    helps = field_help(LinkSettings)
    for key in LINK_KEYS:
        unit = {"delay_ms": "MS", "jitter_ms": "MS", "range": "M"}.get(key)
        p.add_argument(option_name(key), dest=key, type=float, default=None, metavar=unit, help=helps[key])
    p.add_argument("--pair", metavar="A,B", help="change only the link between nodes A and B (both ways)")
