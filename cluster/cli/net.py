"""The network side of `rafting-cluster`: `up --netns`, and the verbs

    rafting-cluster partition A,B [C,D,E]    # the groups may not hear each other
    rafting-cluster isolate N|leader         # node N hears no one
    rafting-cluster heal

In a `--netns` run these move or take down links (cluster/supervisor/netns.py); in a
loopback run they ask the nodes to drop each other's messages, as before.
Either way the answer says which of the two was done.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time

from cluster.cli.control import ask_supervisor, parse_node
from cluster.cli.verbs import Verbs
from cluster.supervisor import netns, netns_reaper
from cluster.actions import ActionError
from cluster.supervisor.netns import NetnsError
from cluster.rundir import RunDir, alive
from rafting import cluster_file
from rafting.settings import Settings

__all__ = ["NetnsError", "plan", "place", "down", "add_verbs", "parse_groups"]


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
    problems = netns_reaper.cleanup(run.path, [run.pid(n) for n in run.node_ids()])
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


def _command(verb: str):
    def command(args) -> int:
        run = RunDir.open(args.run_dir)
        request: dict = {"verb": verb}
        if verb == "partition":
            request["group"] = parse_groups(run, args.groups)
        elif verb == "isolate":
            request["node"] = args.id if args.id in ("leader", "follower") else parse_node(run, args.id)
        print(ask_supervisor(run, request)["done"])
        return 0

    return command


def add_verbs(verbs: Verbs) -> None:
    p = verbs.add("partition", _command("partition"), "cut the cluster in two groups that cannot hear each other "
                  "(--netns: links moved onto separate bridges; else the nodes drop messages)")
    p.add_argument("groups", nargs="+", metavar="GROUP", help="node ids separated by commas, e.g. 0,1 2,3,4")
    verbs.add("isolate", _command("isolate"), "cut one node off from every other (--netns: its link taken "
              "down)").add_argument("id", help="node id, or leader / follower")
    verbs.add("heal", _command("heal"), "end every partition and isolation")
