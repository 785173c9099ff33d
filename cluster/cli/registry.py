"""Which module holds which verb of `rafting-cluster`, and the parser built
from them.  Each verb group (cluster/cli/<group>.py) owns its verbs' options
(`add_verbs`) and what they do; only the group of the verb named on the
command line is imported, so `status` loads neither the supervisor nor
uvloop.  A bare `rafting-cluster`, `--help` or an unknown verb loads them all."""

from __future__ import annotations

import argparse
import importlib

from cluster.cli.verbs import Verbs

GROUPS: dict[str, tuple[str, ...]] = {  # in the order `--help` lists them
    "start": ("up", "run"),
    "live": ("status", "logs", "kill", "pause", "resume", "restart", "join", "leave", "transfer", "reshape", "down"),
    "read": ("plot", "events", "check", "summary"),
    "net": ("partition", "isolate", "heal"),
    "links": ("links",),
    "abstain": ("forget-lost-tail",),
    "chaos": ("chaos",),
    "web": ("web",),
}

_VALUED = {"--log-level"}  # the program's options that take a value


def named_verb(argv: list[str]) -> str | None:
    """The verb on a command line (the first word that is not a program option)."""
    skip = False
    for word in argv:
        if skip:
            skip = False
        elif word in _VALUED:
            skip = True
        elif not word.startswith("-"):
            return word
    return None


def groups_for(verb: str | None) -> list[str]:
    return [group for group, verbs in GROUPS.items() if verb in verbs] or list(GROUPS)


def version() -> str:
    from importlib import metadata

    try:
        return metadata.version("rafting")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def build_parser(doc: str, argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for `argv` (all verbs if None); `doc` is the program's
    description (cluster/cli/__init__.py's docstring)."""
    summary, _, rest = doc.partition("\n\n")
    parser = argparse.ArgumentParser(prog="rafting-cluster", description=summary.replace("`", "").strip(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=rest)
    parser.add_argument("--log-level", default="WARNING", help="logging level (default: WARNING)")
    parser.add_argument("--version", action="version", version=f"rafting-cluster {version()}")
    verbs = Verbs(parser.add_subparsers(dest="verb", metavar="VERB"))
    for group in groups_for(None if argv is None else named_verb(argv)):
        importlib.import_module(f"cluster.cli.{group}").add_verbs(verbs)
    return parser


def supervise_parser() -> argparse.ArgumentParser:
    """The detached supervisor's command line (internal; never listed)."""
    from pathlib import Path

    from cluster.cli.start import cmd_supervise

    p = argparse.ArgumentParser(prog="rafting-cluster _supervise")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--duration", type=float)
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=cmd_supervise)
    return p
