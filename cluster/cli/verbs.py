"""What a verb group's `add_verbs` is handed: the subcommands of
`rafting-cluster` being built, and the two argument shapes most verbs share
(the run directory, a node).  Only argparse here, so that naming a verb
costs nothing beyond its own module (cluster/cli/registry.py)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Callable

RUN_DIR_HELP = "the run directory (default: runs/latest)"
NEW_RUN_DIR_HELP = "a new directory for the run (default: runs/<timestamp>, with runs/latest pointing at it)"


class Verbs:
    """The subcommands: `add` one, give it a node argument with `node_arg`."""

    def __init__(self, subparsers) -> None:
        self._subparsers = subparsers

    def add(self, name: str, func: Callable[[argparse.Namespace], int], help_text: str,
            run_dir: bool = True) -> argparse.ArgumentParser:
        parser = self._subparsers.add_parser(name, description=help_text, help=help_text)
        parser.set_defaults(func=func)
        if run_dir:
            parser.add_argument("--run-dir", type=Path, default=None, help=RUN_DIR_HELP)
        return parser

    @staticmethod
    def node_arg(parser: argparse.ArgumentParser, what: str) -> argparse.ArgumentParser:
        parser.add_argument("id", help=f"the node {what}: its id (as `status` lists them), or leader, follower, "
                            "next (the voter after the leader) or last-killed")
        return parser
