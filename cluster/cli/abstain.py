"""`rafting-cluster forget-lost-tail ID --yes-i-accept-losing-committed-entries`:
the operator's way out when abstention blocks elections.

A node whose storage lost synced entries abstains from elections until it
holds again every entry it may have acknowledged (rafting/raft/lost_tail.py);
when a majority of the voters truly lost records that no other node holds,
that never happens and no election can succeed (`status` says so).  This
verb asks the node itself -- over its admin port, so it works without a
supervisor too (nodes started by hand, a deployment's --cluster file) -- to
end its abstention, as etcd's --force-new-cluster ends a lost quorum: at a
risk, which the operator must accept in so many words.  A node that is down
is given `rafting-node ... --forget-lost-tail` when it is started.

Exit 0 only once the node answered that it no longer abstains (its hard
state saying so is durable); 1 with the reason otherwise: refused without
the flag, not abstaining, unreachable.
"""

from __future__ import annotations

from pathlib import Path

from cluster.cli.deployment import FileView
from cluster.cli.verbs import Verbs
from cluster.cli.control import CliError, Failed
from cluster.rundir import RunDir, RunDirError
from rafting.abstention import FORGET_FLAG, RISK

ANSWER_S = 5.0
"""How long the node may take to answer (it saves its hard state first: one fsync)."""


def cmd_forget_lost_tail(args) -> int:
    if not args.accept_risk:
        raise Failed(f"refused: ending node {args.id}'s abstention from elections risks this: {RISK}.  "
                     f"Give {FORGET_FLAG} to accept that risk")
    address, cluster_id, token = _target(args)
    from rafting.net import admin_request_sync
    from rafting.net.errors import NetError

    where = f"{address[0]}:{address[1]}"
    try:
        answer = admin_request_sync(address, cluster_id, token, {"op": "forget_lost_tail"}, timeout=ANSWER_S)
    except (NetError, OSError) as exc:
        raise Failed(f"node {args.id} at {where} cannot be reached ({exc}); if it is down, start it with "
                     "`rafting-node ... --forget-lost-tail`") from None
    if "error" in answer:
        raise Failed(f"node {args.id} at {where}: {answer['error']}")
    print(f"{answer['done']} (its events.csv and log name the risk taken)")
    return 0


def _target(args) -> tuple[tuple[str, int], str, str]:
    """(address, cluster id, token) of the node, from the run directory or a deployment's cluster file."""
    try:
        node_id = int(args.id)
    except ValueError:
        raise CliError(f"node id must be a number, got {args.id!r}") from None
    if args.cluster is not None:
        view = FileView(args.cluster, args.token_file)
        if node_id not in view.nodes:
            raise CliError(f"no node {node_id} in {args.cluster} (nodes: {', '.join(map(str, view.node_ids()))})")
        return view.address(node_id), view.settings().cluster.cluster_id, view.token()
    run = RunDir.open(args.run_dir)
    if node_id not in run.node_ids():
        raise CliError(f"no node {node_id} in {run.path} (nodes: {', '.join(map(str, run.node_ids())) or 'none'})")
    try:
        token = Path(args.token_file).read_text().strip() if args.token_file else run.token()
    except OSError as exc:
        raise CliError(f"cannot read the token file: {exc}") from None
    try:
        return run.address(node_id), run.settings().cluster.cluster_id, token
    except RunDirError as exc:
        raise CliError(str(exc)) from None


def add_verbs(verbs: Verbs) -> None:
    p = verbs.node_arg(verbs.add("forget-lost-tail", cmd_forget_lost_tail,
                      "end a node's abstention from elections (its storage lost synced entries), at a risk"),
                 "that abstains")
    p.description = ("end a node's abstention from elections after its storage lost synced entries -- the way "
                     f"out when a majority abstains and no leader can be elected.  The risk: {RISK}.")
    p.add_argument(FORGET_FLAG, dest="accept_risk", action="store_true",
                   help="accept the risk named above (without it the verb refuses, exit 1)")
    p.add_argument("--cluster", metavar="FILE", help="a deployment's cluster file: the node it names "
                   "(instead of a run directory)")
    p.add_argument("--token-file", type=Path, help="the cluster token (default: the run directory's token, "
                   "else $RAFTING_TOKEN with --cluster)")
