"""`rafting-node`: run one agent -- one process, one Raft node -- in the foreground.

    rafting-node --id 0 --agents 5 --data-dir runs/manual/nodes/0 --token-file runs/manual/token
    rafting-node --cluster cluster.toml --id 2 --token-file /etc/rafting/token
    rafting-node --cluster cluster.toml --id 5 --join --address 10.0.0.6:4321 --data-dir /var/lib/rafting

Node i listens on host:base_port+i; the founding members are 0 .. agents-1
(or those named by --peers).  With a cluster file (--cluster, see
docs/deploy.md) node i listens on its [nodes] entry's address only, and the
founders are the file's nodes.  A node started with --join begins outside the
cluster and waits for the leader to add it; one that is not in the cluster
file is given its own address with --address, and the others learn it from
the configuration entry that adds it.  Settings may come from a cluster.toml
(--config, else the cluster file) with options laid over it.  SIGTERM stops
it cleanly.  --forget-lost-tail ends, at start and at the risk it names, a
node's abstention from elections after its storage lost synced entries.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import os
import sys
from pathlib import Path

from rafting import cluster_file
from rafting.addresses import AddressBook, parse_peers
from rafting.abstention import RISK
from rafting.agent import Agent
from rafting.net.limits import raise_nofile_limit
from rafting.options import add_options, from_options
from rafting.settings import Settings, SettingsError


def read_token(args) -> str:
    if args.token_file:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            raise SystemExit(f"rafting-node: cannot read token file: {exc}")
    else:
        token = os.environ.get("RAFTING_TOKEN", "")
    if not token:
        raise SystemExit("rafting-node: no cluster token: give --token-file or set RAFTING_TOKEN")
    return token


def load_settings(args) -> Settings:
    config = args.config or getattr(args, "cluster.cluster_file", None)
    base = Settings.from_file(config) if config else Settings()
    settings = from_options(args, base)
    if settings.cluster.cluster_file:
        nodes = cluster_file.nodes_of(settings.cluster.cluster_file)
        if sorted(nodes) != list(range(len(nodes))):
            raise SettingsError(f"{settings.cluster.cluster_file}: [nodes] must number the founders 0..{len(nodes) - 1} "
                                f"(the formation's agents), got {sorted(nodes)}")
        settings = dataclasses.replace(settings, cluster=dataclasses.replace(settings.cluster, agents=len(nodes)))
    try:
        return settings.validate()
    except SettingsError as exc:
        if config and not _valid(base):  # the file's own value, not an option's
            raise SettingsError(f"{config}: {exc}") from None
        raise


def _valid(settings: Settings) -> bool:
    try:
        settings.validate()
    except SettingsError:
        return False
    return True


def placement(args, settings: Settings) -> tuple[Path, dict[int, tuple[str, int]] | None]:
    """This node's data directory and the founders' addresses (plus its own)."""
    data_dir = args.data_dir
    if not settings.cluster.cluster_file:
        if args.address:
            if not args.join:
                raise SettingsError("--address without --cluster is for a joining node (give --join)")
            return _need(data_dir), dict(args.peers or {}) | {args.id: args.address}
        return _need(data_dir), args.peers
    where = settings.cluster.cluster_file
    nodes = cluster_file.nodes_of(where)
    peers = {n: e.address for n, e in nodes.items()}
    entry = nodes.get(args.id)
    if entry is not None:
        if args.address and args.address != entry.address:
            raise SettingsError(f"{where}: node {args.id} listens on {entry}; --address is for a node not in the file")
        return _need(data_dir or (Path(entry.data_dir) if entry.data_dir else None)), peers
    if not (args.join and args.address):
        # --join only decides what an empty log starts from, so it is given on every start of such a node.
        raise SettingsError(f"{where}: node {args.id} is not in [nodes]; a node outside the file is started with "
                            f"--join and --address HOST:PORT (its own address, which the leader adds to the "
                            f"configuration)")
    return _need(data_dir), peers | {args.id: args.address}


def _need(data_dir: Path | None) -> Path:
    if data_dir is None:
        raise SettingsError("no data directory: give --data-dir (or data_dir in the node's [nodes] entry)")
    return data_dir


def _address(text: str) -> tuple[str, int]:
    try:
        return cluster_file.parse_address(text, "--address")
    except SettingsError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _ids(text: str) -> list[int]:
    try:
        return sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"node ids separated by commas, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    summary, _, rest = __doc__.partition("\n\n")  # the summary once, the rest after the options
    parser = argparse.ArgumentParser(prog="rafting-node", description=summary.replace("`", ""),
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=rest)
    parser.add_argument("--id", type=int, required=True, help="this node's id (its agent's number)")
    parser.add_argument("--data-dir", type=Path, help="where the node keeps its log and CSV files "
                        "(default: the node's data_dir in the cluster file)")
    parser.add_argument("--address", type=_address, metavar="HOST:PORT",
                        help="this node's own address, when it is not in the cluster file (a joining node)")
    parser.add_argument("--token-file", help="file holding the cluster token (else $RAFTING_TOKEN)")
    parser.add_argument("--peers", type=parse_peers, help="ID=HOST:PORT,... of the founding members "
                        "(default: 0..agents-1 on host:base_port+i)")
    parser.add_argument("--join", action="store_true", help="start outside the cluster, to be added by the leader")
    # An act, once, at this start -- not a setting: kept in a settings file it
    # would end, unseen, every later abstention of the node.
    parser.add_argument("--forget-lost-tail", action="store_true",
                        help="if this node abstains from elections (its storage lost synced entries), end that at "
                             f"start, as `rafting-cluster forget-lost-tail` does for a running node; the risk: {RISK}")
    parser.add_argument("--config", type=Path, help="a cluster.toml to take settings from")
    parser.add_argument("--exit-with-parent", type=int, metavar="PID", help="stop when process PID is no longer the parent")
    parser.add_argument("--block", type=_ids, default=[], metavar="ID,...",
                        help="drop the traffic of these peers from the start (the partition in force, "
                             "given by the supervisor to a node it starts inside one)")
    parser.add_argument("--log-level", default="INFO", help="logging level (default: INFO)")
    add_options(parser, "rafting-node")  # every setting, from rafting/settings.py
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format=f"%(asctime)s node {args.id} %(levelname)s %(name)s: %(message)s")
    try:
        settings = load_settings(args)
        data_dir, peers = placement(args, settings)
    except SettingsError as exc:
        parser.error(str(exc))
    founders = sorted(args.peers) if args.peers else list(range(settings.cluster.agents))
    has_state = (data_dir / "raft").is_dir() and any((data_dir / "raft").iterdir())
    if args.id not in founders and not args.join and not has_state:
        # Not a founder, never joined, not told to join: it would wait forever
        # for a leader that will never add it.
        parser.error(f"node {args.id} is not a founding member (founders: {_span(founders)}) and has no "
                     f"state in {data_dir}: give --join to start outside the cluster and wait for the "
                     f"leader to add it, or --agents {args.id + 1} to found a cluster it belongs to")
    token = read_token(args)
    describe(data_dir, args.id, settings, peers)
    agent = Agent(args.id, settings, data_dir, token, peers=peers, join=args.join,
                  parent_pid=args.exit_with_parent, forget_lost_tail=args.forget_lost_tail,
                  blocked=args.block)
    try:
        import uvloop
        runner = uvloop.run
    except ImportError:  # pragma: no cover - uvloop is a dependency, but not on every platform
        runner = asyncio.run
    raise_nofile_limit()  # the soft default is the shell's accident (rafting/net/limits.py)
    return runner(agent.run())


def describe(data_dir: Path, node_id: int, settings: Settings, peers) -> None:
    """pid, address and settings.toml in the data directory, so that a node
    started by hand can be inspected (`rafting-cluster status --run-dir DIR`)."""
    host, port = AddressBook.of(settings, peers).address(node_id)
    data_dir.mkdir(parents=True, exist_ok=True)
    (data_dir / "pid").write_text(f"{os.getpid()}\n")
    (data_dir / "address").write_text(f"{host}:{port}\n")
    (data_dir / "settings.toml").write_text(settings.to_toml())


def _span(ids: list[int]) -> str:
    return f"{ids[0]}..{ids[-1]}" if ids and ids == list(range(ids[0], ids[-1] + 1)) else ", ".join(map(str, ids))


if __name__ == "__main__":
    sys.exit(main())
