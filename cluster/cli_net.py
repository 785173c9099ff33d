"""The network side of `rafting-cluster`: `up --netns`, and the verbs

    rafting-cluster partition A,B [C,D,E]    # the groups may not hear each other
    rafting-cluster isolate N|leader         # node N hears no one
    rafting-cluster heal
    rafting-cluster status --cluster /etc/rafting/cluster.toml --token-file T   # a deployment, no run directory

In a `--netns` run these move or take down links (cluster/netns.py); in a
loopback run they ask the nodes to drop each other's messages, as before.
Either way the answer says which of the two was done.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time

from cluster import netns
from cluster.actions import ActionError
from cluster.netns import NetnsError
from cluster.rundir import RunDir, RunDirError, alive
from rafting import cluster_file
from rafting.settings import Settings

__all__ = ["NetnsError", "plan", "place", "down", "add_verbs", "parse_groups", "FileView"]


def plan(settings: Settings) -> netns.Network:
    """Check that namespaces can be made and the block is free; pick the run's names."""
    netns.require()
    if settings.cluster.cluster_file:
        raise NetnsError("--netns makes its own cluster file; do not give --cluster-file too")
    return netns.Network.plan(settings.cluster.base_port)


def place(run: RunDir, settings: Settings, network: netns.Network) -> tuple[Settings, dict]:
    """The run's settings pointed at its own cluster.toml, which gets a [nodes] table."""
    network.save(run.path)
    nodes = {i: network.address(i) for i in range(settings.cluster.agents)}
    settings = dataclasses.replace(settings, cluster=dataclasses.replace(
        settings.cluster, cluster_file=str(run.config_file.resolve())))
    return settings, cluster_file.dump(nodes)


def down(run: RunDir) -> list[str]:
    """After the supervisor is gone: stop its reaper, delete what is left of the network."""
    reaper = _read_pid(run.path / netns.REAPER_PID_FILE)
    if reaper and alive(reaper):
        os.kill(reaper, signal.SIGTERM)
        deadline = time.monotonic() + 5
        while alive(reaper) and time.monotonic() < deadline:
            time.sleep(0.05)
    (run.path / netns.REAPER_PID_FILE).unlink(missing_ok=True)
    problems = netns.cleanup(run.path, [run.pid(n) for n in run.node_ids()])
    return problems


def _read_pid(path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def parse_groups(run: RunDir, texts: list[str]) -> list[int]:
    """`A,B [C,D,E]` to the group cut off; a second group must be the rest."""
    known = set(run.node_ids())
    groups = []
    for text in texts:
        try:
            group = sorted({int(x) for x in text.split(",") if x.strip()})
        except ValueError:
            raise ActionError(f"a group is node ids separated by commas, got {text!r}") from None
        if not group:
            raise ActionError(f"empty group {text!r}")
        unknown = set(group) - known
        if unknown:
            raise ActionError(f"no node {', '.join(map(str, sorted(unknown)))} in {run.path} "
                           f"(nodes: {', '.join(map(str, sorted(known)))})")
        groups.append(group)
    if len(groups) > 2:
        raise ActionError("partition takes two groups (the second defaults to every other node)")
    if len(groups) == 2:
        if set(groups[0]) & set(groups[1]):
            raise ActionError(f"node(s) {sorted(set(groups[0]) & set(groups[1]))} are in both groups")
        if set(groups[0]) | set(groups[1]) != known:
            raise ActionError(f"the two groups must hold every node ({sorted(known)}); "
                           f"left out: {sorted(known - set(groups[0]) - set(groups[1]))}")
    if set(groups[0]) == known:
        raise ActionError("a partition needs nodes on both sides")
    return groups[0]


def _cmd(verb: str, control, node_id):
    def command(args) -> int:
        run = RunDir.open(args.run_dir)
        request: dict = {"verb": verb}
        if verb == "partition":
            request["group"] = parse_groups(run, args.groups)
        elif verb == "isolate":
            request["node"] = args.id if args.id in ("leader", "follower") else node_id(run, args.id)
        print(control(run, request)["done"])
        return 0

    return command


def add_verbs(verb, control, node_id) -> None:
    """Register partition, isolate and heal with the CLI's `verb` helper
    (`control` and `node_id` are the CLI's own: its errors stay its own)."""
    p = verb("partition", _cmd("partition", control, node_id), "cut the cluster in two groups that cannot hear each other "
             "(--netns: links moved onto separate bridges; else the nodes drop messages)")
    p.add_argument("groups", nargs="+", metavar="GROUP", help="node ids separated by commas, e.g. 0,1 2,3,4")
    verb("isolate", _cmd("isolate", control, node_id), "cut one node off from every other (--netns: its link taken down)").add_argument(
        "id", help="node id, or leader / follower")
    verb("heal", _cmd("heal", control, node_id), "end every partition and isolation")


class FileView:
    """What `status` reads from a run directory, read from a deployment's
    cluster file instead: the founders' addresses, the token, no pids."""

    def __init__(self, path, token_file) -> None:
        self.path = path
        self.nodes = cluster_file.load(path)
        self.token_file = token_file

    def settings(self) -> Settings:
        settings = Settings.from_file(self.path)
        return dataclasses.replace(settings, cluster=dataclasses.replace(settings.cluster, cluster_file=str(self.path)))

    def token(self) -> str:
        try:
            token = open(self.token_file).read().strip() if self.token_file else os.environ.get("RAFTING_TOKEN", "")
        except OSError as exc:
            raise RunDirError(f"cannot read the token file: {exc}") from None
        if not token:
            raise RunDirError("no cluster token: give --token-file or set RAFTING_TOKEN")
        return token

    def node_ids(self) -> list[int]:
        return sorted(self.nodes)

    def pid(self, node_id: int) -> None:
        return None

    def address(self, node_id: int, settings=None) -> tuple[str, int]:
        return self.nodes[node_id].address
