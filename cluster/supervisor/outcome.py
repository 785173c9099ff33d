"""What a verb asked for, and whether it happened.

The supervisor carries out a verb from another shell at once (`perform`) and
then, before it answers, waits -- within a bound -- for the outcome to be
visible: a killed process gone, a paused one stopped, a restarted node
answering, the leadership with the node it was handed to, a joined node a
member, a node that left out of a committed configuration and stopped, a
partition, isolation or heal held by every node that runs (and a resumed
node holding the one in force), a change of the links held by every node
that runs.  The answer says which; a verb exits 0 only
when it happened (`{"error": reason}` otherwise).  A scenario's schedule
does not wait: it reads its outcome off the run afterwards.
"""

from __future__ import annotations

import asyncio
import signal
import time

from cluster import process
from cluster.actions import Action, ActionError, NotMade
from cluster.supervisor.membership import LEAVE_COMMIT_S, STOP_S
from cluster.supervisor.reach import not_applied
from cluster.supervisor.voters import target_size
from rafting.net import AdminClient

BOUNDS_S = {"kill": 5.0, "pause": 3.0, "resume": 3.0, "restart": 15.0, "transfer": 5.0, "join": 40.0,
            "leave": LEAVE_COMMIT_S + STOP_S + 2.0, "partition": 5.0, "isolate": 5.0, "heal": 5.0,
            "reshape": 8.0, "links": 5.0}
"""How long each verb waits for its outcome before it reports failure (a
leave's own bounds fit in its: it must not stop a node after saying it failed)."""
ROLE_S = 3.0
"""At least this long, after a join's bound if need be, for each new node to
say its role itself (`_joined`)."""


async def outcome(sup, action: Action, reply: dict) -> dict:
    """Wait for `action` (already performed; `reply` is what perform said) to
    take effect; return the reply with `done` saying what happened, or raise
    ActionError with the reason it did not."""
    bound = BOUNDS_S.get(action.do)
    if bound is None:
        return reply
    node_id = reply.get("node")
    node = sup.nodes.get(node_id)
    task = reply.pop("_task", None)
    deadline = time.monotonic() + bound

    async def until(predicate, poll: float = 0.02) -> bool:
        while time.monotonic() < deadline:
            if predicate():
                return True
            await asyncio.sleep(poll)
        return predicate()

    pid = node.proc.pid if node is not None and node.proc is not None else None
    if action.do == "kill" and action.signal == "STOP" or action.do == "pause":
        if not await until(lambda: process.state(pid) == process.STOPPED):
            raise ActionError(f"node {node_id} (pid {pid}) is not stopped {bound:g} s after SIGSTOP")
        return reply | {"done": f"paused {node_id} (pid {pid}, SIGSTOP): it is stopped"}
    if action.do == "kill" and action.signal == "CONT" or action.do == "resume":
        if not await until(lambda: process.state(pid) != process.STOPPED):
            raise ActionError(f"node {node_id} (pid {pid}) is still stopped {bound:g} s after SIGCONT")
        done = f"resumed {node_id} (pid {pid}, SIGCONT): it runs"
        if not await until(lambda: node_id not in sup.reach_owed()):  # what changed while it was stopped
            raise ActionError(f"{done}, but it does not hold the fault state in force ({sup.reach_held(node_id)}) "
                              f"{bound:g} s later: {sup.reach_owed().get(node_id)}; the supervisor keeps trying")
        return reply | {"done": f"{done}, {sup.reach_held(node_id)}"}
    if action.do in ("partition", "isolate", "heal"):
        # Every node that runs answers, but a paused one cannot: named at once, given the state when it resumes.
        await until(lambda: all(sup.nodes[n].paused for n in sup.reach_owed()))
        owed = sup.reach_owed()
        if owed:
            raise ActionError(f"{reply['done']}, but {not_applied(owed)}")
        return reply
    if action.do == "links":
        # As a partition: a paused node cannot answer; it is named, and told when it resumes.
        await until(lambda: all(sup.nodes[n].paused for n in sup.links_owed()))
        owed = sup.links_owed()
        if owed:
            why = ", ".join(f"node {n} (" + ("paused (SIGSTOP): told when it resumes" if sup.nodes[n].paused
                                             else "no answer yet") + ")" for n in owed)
            raise ActionError(f"{reply['done']}, but not held yet by {why}; the supervisor keeps trying")
        return reply | {"done": reply["done"] + ", held by every node that runs"}
    if action.do == "kill":
        if not await until(lambda: not node.running):
            raise ActionError(f"node {node_id} (pid {pid}) still runs {bound:g} s after SIG{action.signal}")
        code = node.proc.returncode
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
        return reply | {"done": f"node {node_id} (pid {pid}) is gone: {how}"}
    if action.do == "restart":
        while time.monotonic() < deadline and node.running:
            st = await _ask(sup, node_id)  # its own connection: the poller has one too
            if st is not None:
                return reply | {"done": f"restarted {node_id} (pid {pid}): it answers, "
                                        f"{st.get('role')} in term {st.get('term')}, {sup.reach_held(node_id)}"}
            await asyncio.sleep(0.1)
        why = "it exited" if not node.running else "it does not answer"
        raise ActionError(f"node {node_id} (pid {pid}) was started but {why} after {bound:g} s; "
                          f"see {sup.run_dir.node_dir(node_id) / 'node.log'}")
    if action.do == "reshape":
        answer = await _task_result(task, deadline)
        if answer is None:
            raise ActionError(f"reshape: the leader did not answer within {bound:g} s")
        if "error" in answer:
            raise ActionError(f"reshape refused: {answer['error']}")
        return reply | {"done": answer.get("done", "reshaped")}
    if action.do == "transfer":
        answer = await _task_result(task, deadline)
        if answer is None:
            raise ActionError(f"transfer to {node_id}: the leader did not answer within {bound:g} s")
        if "error" in answer:  # refused, or not reached: no TimeoutNow went out
            raise NotMade(f"transfer to {node_id} refused by the leader: {answer['error']}")
        if not await until(lambda: sup.leader == node_id):
            state = process.state(pid)
            why = {process.STOPPED: "it is paused (SIGSTOP)", process.GONE: "it is not running"}.get(
                state, f"the leader is {sup.leader if sup.leader is not None else 'unknown'}")
            raise ActionError(f"node {node_id} did not become leader within {bound:g} s: {why}")
        return reply | {"done": f"leadership moved to {node_id} (term {sup.term})"}
    if action.do == "join":
        ids = reply.pop("nodes", [node_id])
        errors = await _task_result(task, deadline, default=None)
        if errors is None:
            raise ActionError(f"join {', '.join(map(str, ids))}: not finished within {bound:g} s")
        by = max(deadline, time.monotonic() + ROLE_S)
        lines = await asyncio.gather(*(_joined(sup, n, error, by) for n, error in zip(ids, errors)))
        text = "\n".join(line for _, line in lines)  # one line per node
        if not all(ok for ok, _ in lines):
            raise ActionError(text)
        return reply | {"done": text}
    if action.do == "leave":
        error = await _task_result(task, deadline, default="timed out")
        if error == "timed out":
            raise ActionError(f"{action.do} {node_id}: not finished within {bound:g} s")
        if error:
            raise ActionError(f"{action.do} {node_id}: {error}")
        return reply | {"done": f"node {node_id} left the formation and the cluster (a configuration without it "
                                f"is committed), and stopped"}
    return reply


async def _joined(sup, node_id: int, error: str | None, by: float) -> tuple[bool, str]:
    """(joined?, the line that says so) for one node of a join: the role
    it has by its own status, once its log holds the join's last
    configuration entry for it (the leader's status, polled now and then,
    lags: it called both nodes of `join --count 2` learners after both were
    promoted)."""
    if error:
        return False, f"join {node_id}: {error}"
    entry = sup.nodes[node_id].join_config
    st = None
    while True:
        st = await _ask(sup, node_id) or st
        if st is not None and st.get("config_index", 0) >= entry or time.monotonic() >= by:
            break
        await asyncio.sleep(0.05)
    if st is None:
        return False, f"join {node_id}: it joined, but does not answer its own status: its role is unknown"
    if st.get("config_index", 0) < entry:
        return False, (f"join {node_id}: its log does not hold its configuration entry {entry} yet (its latest is "
                       f"{st.get('config_index')}), so its role is not known; it says {st.get('membership')}")
    membership = st.get("membership")
    if membership == "voter":
        member = "a voter"
    elif membership == "learner":
        members = len(set(st.get("voters", ())) | set(st.get("learners", ())))
        full = len(st.get("voters", ())) >= target_size(sup.keeper.voters_setting, members)
        member = "a learner" + (" (the voting set is full)" if full else "")
    else:
        return False, f"join {node_id}: its own configuration (entry {st.get('config_index')}) does not name it"
    return True, f"node {node_id} joined the cluster as {member}, and the formation"


async def _ask(sup, node_id: int) -> dict | None:
    """The node's status, or None while it does not answer (quietly: it is starting)."""
    client = AdminClient(sup._addr(node_id), sup.settings.cluster.cluster_id, sup.token, timeout=1.0)
    try:
        return await client.request({"op": "status"})
    except Exception:  # noqa: BLE001 - not up yet
        return None
    finally:
        await client.close()


async def _task_result(task, deadline: float, default=None):
    if task is None:
        return default
    try:
        async with asyncio.timeout(max(0.0, deadline - time.monotonic())):  # not wait_for: see rafting/aio.py
            return await asyncio.shield(task)
    except TimeoutError:
        return default
