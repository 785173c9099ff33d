"""`rafting-cluster chaos --seed S --duration D`: seeded random faults over a
running cluster, through its supervisor, keeping a majority of the voters up.

Each round looks at the cluster as it is now -- the supervisor's `info` (who
leads, the voting set, which processes run or are paused) and, for the nodes
a fault needs, their own answer to `status` -- and picks a fault and its
target among the nodes that are up and answering.  The supervisor's view of
the leader lags a poll round behind a kill, so a target named by a word
("leader", "next") could be a node chaos had just killed: its transfer went
to a dead leader, and chaos failed itself on a race it made.  Now every
target is a node id chosen here.

A fault rests on premises (`Premise`): the node it goes through leads, its
target runs and answers, is a voter.  A premise that does not hold when the
fault is about to be asked for skips it, with the reason.  If the supervisor
answers that nothing was done (`Failed.made` is False: cluster/actions.py
NotMade) and a premise no longer holds, the cluster's state changed under
the fault: it is reported skipped, with the reason, and not held against the
run.  A fault refused while its premises still hold -- a reason of the
cluster's own -- and one that was made but did not turn out are failures:
chaos exits 1.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Callable, Protocol

from cluster.cli.control import CliError, Failed, ask_supervisor, no_supervisor
from cluster.cli.verbs import Verbs
from cluster.rundir import RunDir


class Cluster(Protocol):
    """What chaos needs of a running cluster (`Live`; a test hands in a stand-in)."""

    def gone(self) -> str | None: ...  # why the supervisor no longer answers, if it does not
    def info(self) -> dict: ...  # the supervisor's `info`
    def act(self, request: dict) -> dict: ...  # a verb, answered once it happened; raises Failed
    def own(self, ids: list[int]) -> dict[int, dict]: ...  # each node's own status row (cluster/status.py)


class Live:
    """A run's supervisor and nodes, as the CLI reaches them."""

    def __init__(self, run: RunDir) -> None:
        self.run = run
        self._settings = run.settings()

    def gone(self) -> str | None:
        return None if self.run.supervisor_pid() is not None else no_supervisor(self.run)

    def info(self) -> dict:
        return ask_supervisor(self.run, {"verb": "info"})

    def act(self, request: dict) -> dict:
        return ask_supervisor(self.run, request)

    def own(self, ids: list[int]) -> dict[int, dict]:
        from cluster import status

        addresses = {n: self.run.address(n, self._settings) for n in ids}
        rows = status.snapshot(self.run, addresses, self._settings.cluster.cluster_id, self.run.token(),
                               status.bound_for(len(ids)))
        return {row["id"]: row for row in rows}


@dataclass(frozen=True)
class Premise:
    """Something a fault needs to be true of `node` to be made as asked:
    it "leads" (the supervisor's leader, and a leader by its own status),
    "answers" (its own status), "votes" (in the voting set), "runs" or is
    "down" (its process, by the supervisor)."""

    node: int
    needs: str

    def broken(self, info: dict, rows: dict[int, dict]) -> str | None:
        """Why it does not hold, or None if it does."""
        n, node = self.node, info["nodes"].get(str(self.node), {})
        row = rows.get(n, {})
        if self.needs == "down":
            return f"node {n} is running" if node.get("running") else None
        if not node.get("running") or node.get("left"):
            return f"node {n} is not running"
        if self.needs == "votes":  # by the leader's own word if it was asked, else the supervisor's
            leaders = [r for r in rows.values() if r.get("role") == "leader" and r.get("voters") is not None]
            voters = leaders[0]["voters"] if leaders else info.get("voters") or ()
            return None if n in voters else f"node {n} is not a voter"
        if self.needs in ("answers", "leads") and row.get("age_ms") is None:
            return f"node {n} does not answer ({row.get('why') or 'no answer'})"
        if self.needs == "leads":
            if info.get("leader") != n:
                return f"node {n} is not the leader any more (the supervisor's leader: {info.get('leader')})"
            if row.get("role") != "leader":
                return f"node {n} is not the leader any more (it is a {row.get('role')} in term {row.get('term')})"
        return None


def broken(cluster: Cluster, premises: list[Premise]) -> str | None:
    """The first premise that does not hold now, or None."""
    if not premises:
        return None
    info = cluster.info()
    asked = sorted({p.node for p in premises if p.needs in ("answers", "leads")})
    rows = cluster.own(asked) if asked else {}
    return next((why for p in premises if (why := p.broken(info, rows))), None)


def cmd_chaos(args) -> int:
    run = RunDir.open(args.run_dir)
    if run.supervisor_pid() is None:
        raise CliError(no_supervisor(run) + "; chaos needs a running cluster (`rafting-cluster up --detach`)")
    return chaos(Live(run), args.seed, args.duration, args.rate, run.settings().cluster.netns)


def chaos(cluster: Cluster, seed: int, duration: float, rate: float, netns_run: bool,
          say: Callable[[str], None] = lambda line: print(line, flush=True)) -> int:
    """Faults for `duration` seconds, about `rate` a second; 1 if any did not
    happen as asked (a fault skipped because the cluster changed under it is
    not one of those)."""
    rng = random.Random(seed)
    down: list[int] = []  # what chaos took down, and undoes
    paused: list[int] = []
    cut = False  # --netns: real partitions too
    injected = failed = skipped = 0
    end = time.monotonic() + duration
    while time.monotonic() < end:
        time.sleep(rng.uniform(0.2, 1.0) / rate)
        if (why := cluster.gone()) is not None:
            raise Failed(f"{why}; chaos stops after {injected} fault(s)")
        info = cluster.info()
        nodes = {int(n): v for n, v in info["nodes"].items() if not v.get("left")}  # a node that left is gone
        voters = info.get("voters") or sorted(nodes)  # the keeper may have changed them
        live = [n for n, v in sorted(nodes.items()) if v.get("running") and not v.get("paused")]
        down = [n for n in down if not nodes.get(n, {}).get("running")]  # as the processes are, not as planned
        down += [n for n in paused if not nodes.get(n, {}).get("running")]
        paused = [n for n in paused if nodes.get(n, {}).get("running") and nodes[n].get("paused")]
        choices = ["restart"] * bool(down) + ["resume"] * bool(paused)
        if cut:  # a partition ends before anything else can cost the majority
            choices = ["heal"]
        elif may_lose_a_voter(voters, [v for v in voters if v not in live]):
            choices += ["kill-leader", "kill-follower", "pause"]
            if netns_run and not down and not paused:
                choices += ["isolate-leader", "isolate-follower", "partition"]
        choices += ["transfer"]
        what = rng.choice(choices)
        fault = plan(what, rng, info.get("leader"), voters, live, down, paused)
        if isinstance(fault, str):
            say(f"chaos: {what} skipped: {fault}")
            continue
        request, premises = fault
        if (why := broken(cluster, premises)) is not None:
            say(f"chaos: {what} skipped: {why}")
            continue
        injected += 1
        try:
            reply = cluster.act(request)
        except Failed as exc:
            why = None if exc.made else broken(cluster, premises)
            if why is not None:  # nothing was done, and the cluster is not what the fault was chosen on
                skipped += 1
                say(f"chaos: {what} skipped: the cluster changed under it: {why} (the supervisor: {exc})")
            else:
                failed += 1
                say(f"chaos: {what} FAILED: {exc}")
            continue
        if what == "restart":
            down.remove(request["node"])
        elif what == "resume":
            paused.remove(request["node"])
        elif what in ("kill-leader", "kill-follower", "pause"):
            (paused if what == "pause" else down).append(request["node"])
        cut = what != "heal" and (cut or what.startswith("isolate") or what == "partition")
        say(f"chaos: {what}: {reply['done']}")
    cleanup = [{"verb": "heal"}] if cut else []
    cleanup += [{"verb": "resume", "node": n} for n in paused] + [{"verb": "restart", "node": n} for n in down]
    for request in cleanup:
        try:
            say(f"chaos: cleanup: {cluster.act(request)['done']}")
        except Failed as exc:
            failed += 1
            say(f"chaos: cleanup {request['verb']} {request.get('node', '')} FAILED: {exc}")
    say(f"chaos: {injected} fault(s) injected, {failed} did not happen as asked"
        + (f", {skipped} skipped: the cluster changed under them" if skipped else ""))
    return 1 if failed else 0


def plan(what: str, rng: random.Random, leader: int | None, voters: list[int], live: list[int],
         down: list[int], paused: list[int]) -> tuple[dict, list[Premise]] | str:
    """The request for `what` and the premises it rests on, its target
    chosen among the voters that are up (`live`: running, not paused); or
    why there is none."""
    if what == "restart":
        node = rng.choice(down)
        return {"verb": "restart", "node": node}, [Premise(node, "down")]
    if what == "resume":
        node = rng.choice(paused)
        return {"verb": "resume", "node": node}, [Premise(node, "runs")]
    if what == "heal":
        return {"verb": "heal"}, []
    if what == "partition":
        return {"verb": "partition", "group": minority_of_voters(rng, voters, live)}, []
    if what.startswith("isolate"):
        return {"verb": "isolate", "node": what.split("-")[1]}, []
    if leader is None:
        return "no leader right now"
    if what == "kill-leader":
        return {"verb": "kill", "node": leader}, [Premise(leader, "leads")]
    followers = [v for v in voters if v in live and v != leader]
    if not followers:
        return "no voter but the leader is up"
    node = rng.choice(followers)
    if what == "transfer":
        return ({"verb": "transfer", "node": node},
                [Premise(leader, "leads"), Premise(node, "answers"), Premise(node, "votes")])
    return {"verb": "pause" if what == "pause" else "kill", "node": node}, [Premise(node, "answers")]


def may_lose_a_voter(voters: list[int], out: list[int]) -> bool:
    """Would a majority of the voters still be up with one more of them
    down?  chaos keeps a majority of the voters, not of the members:
    learners count towards no quorum (thesis §4.2.1), so with 5 voters
    among 30 agents a count of members let it kill 4 of the 5.  The target
    is a voter (`plan` picks the leader or a voter that follows)."""
    up = [v for v in voters if v not in out]
    return len(up) - 1 > len(voters) // 2


def minority_of_voters(rng: random.Random, voters: list[int], live: list[int]) -> list[int]:
    """A group to cut off that holds fewer than half the voters (at least
    one), so the other side can still elect and commit -- and, if there are
    learners, some of them."""
    up = [v for v in voters if v in live]
    group = rng.sample(up, rng.randint(1, (len(voters) - 1) // 2))
    learners = [n for n in live if n not in voters]
    if learners:
        group += rng.sample(learners, rng.randint(0, len(learners) // 2))
    return sorted(group)


def add_verbs(verbs: Verbs) -> None:
    chaos = verbs.add("chaos", cmd_chaos, "seeded random kills, pauses, restarts and transfers over a running "
                                          "cluster (and partitions in a --netns run)")
    chaos.add_argument("--seed", type=int, required=True, help="the seed of the fault schedule")
    chaos.add_argument("--duration", type=float, required=True, help="seconds")
    chaos.add_argument("--rate", type=float, default=1.0, help="faults per second, roughly (default 1)")
