"""`rafting-cluster status`: every node's state, asked of all nodes at once.

Each node is asked over its admin port at the same moment and given at most
`BOUND_S` to answer, so `status` answers within that bound (plus the time to
start) however many nodes hang; every row says how long after the first
question its answer came (`age_ms`), so rows read at different moments are
marked as such.  A node that does not answer says why: its process is gone
(and, if a failure stopped it, what the node said: "process gone: disk
full: No space left on device", from its status.json), stopped (SIGSTOP:
the kernel still accepts its connections, nobody reads them), the
connection was refused, or no answer came within the bound.  A node that
left the cluster is shown as left and is not counted.  A node that
abstains from elections (its storage lost synced entries) says so in the why
column, with the term it lost them in and what it waits for; a node whose
peers are beyond its radio range ([links] range) names them and their
distances there; when no leader
is known and a majority of the voters abstain, a warning under the table
names them and the way out (`abstention_warning`).

The leader's view of each follower -- Figure 2's nextIndex and matchIndex,
and how it replicates to it (probe, replicate, snapshot) -- is its row's
`followers`, and each follower's row carries its own as `next_index`,
`match_index` and `replication` (the `next/match` column): what a student
watches fall behind and catch up (`with_leaders_view`).  A node answers
`followers` only when asked (`{"op": "status", "followers": true}`): the
supervisor's poll of the leader, ten times a second, does without.
"""

from __future__ import annotations

import asyncio
import json
import time

from cluster import process
from cluster.rundir import RunDir
from rafting.abstention import FORGET_FLAG, RISK
from rafting.net import AdminClient
from rafting.net.errors import HandshakeError

BOUND_S = 0.5
"""How long status waits for any one node (all are asked at once) -- at least."""

BOUND_PER_NODE_S = 0.02
"""... and this much per node asked: the nodes share the machine's cores with
each other and with the client, which does every handshake itself.  On two
cores, 100 nodes (95 learners at nice 19) answered in 0.3-0.8 s: with 0.5 s
for all, 18-95 of them were listed as timed out."""


def bound_for(nodes: int) -> float:
    """The default bound when `nodes` nodes are asked."""
    return max(BOUND_S, BOUND_PER_NODE_S * nodes)

FIELDS = ("role", "membership", "term", "leader", "commit", "applied", "frame", "voters", "learners", "max_error",
          "latency_ms", "lost_tail_term", "lost_tail_index", "followers")
"""What a row takes from the node's own status."""

LEADERS_VIEW = ("next_index", "match_index", "replication")
"""What a follower's row takes from the leader's `followers` (`with_leaders_view`)."""

ROW_KEYS = ("id", "address", "pid", "alive", "state") + FIELDS + LEADERS_VIEW + ("age_ms", "why", "stopped")
"""Every row has every one of these keys (None where unknown), answered or not."""

COLUMNS = (  # (header, least width, right-aligned, row -> text); a new column is one more line
    ("id", 3, True, lambda r: str(r["id"])),
    ("address", 21, False, lambda r: r["address"]),
    ("pid", 7, True, lambda r: _dash(r.get("pid"))),
    ("state", 8, False, lambda r: r["state"]),
    ("role", 9, False, lambda r: r.get("role") or "-"),
    ("member", 7, False, lambda r: r.get("membership") or "-"),
    ("term", 4, True, lambda r: _dash(r.get("term"))),
    ("leader", 6, True, lambda r: _dash(r.get("leader"))),
    ("commit", 7, True, lambda r: _dash(r.get("commit"))),
    ("applied", 7, True, lambda r: _dash(r.get("applied"))),
    ("frame", 6, True, lambda r: _dash(r.get("frame"))),
    ("next/match", 10, True, lambda r: "-" if r.get("next_index") is None else f"{r['next_index']}/{r['match_index']}"),
    ("age_ms", 6, True, lambda r: _dash(r.get("age_ms"))),
    ("why", 0, False, lambda r: r.get("why") or ""),
)


def snapshot(run: RunDir, addresses: dict[int, tuple[str, int]], cluster_id: str, token: str,
             bound: float = BOUND_S) -> list[dict]:
    """One row per node (see the module docstring), all asked at once."""
    return asyncio.run(_snapshot(run, addresses, cluster_id, token, bound))


async def _snapshot(run, addresses, cluster_id, token, bound) -> list[dict]:
    began = time.monotonic()
    rows = await asyncio.gather(*(_row(run, n, addr, cluster_id, token, bound, began)
                                  for n, addr in sorted(addresses.items())))
    return with_leaders_view([dict.fromkeys(ROW_KEYS) | row for row in rows])


def with_leaders_view(rows: list[dict]) -> list[dict]:
    """Each follower's row gets what the leader of the latest term among
    the answers holds for it (the module docstring); a row no leader
    answered for keeps None."""
    leaders = [r for r in rows if r.get("role") == "leader" and r.get("followers")]
    if not leaders:
        return rows
    view = max(leaders, key=lambda r: r.get("term") or 0)["followers"]
    for row in rows:
        mine = view.get(str(row["id"]))
        if mine is not None:
            row |= {"next_index": mine.get("next"), "match_index": mine.get("match"),
                    "replication": mine.get("mode")}
    return rows


async def _row(run: RunDir, node_id: int, addr, cluster_id, token, bound, began) -> dict:
    pid = run.pid(node_id)
    row = {"id": node_id, "address": f"{addr[0]}:{addr[1]}", "pid": pid}
    left = run.node_dir(node_id) / "left"
    state = process.state(pid) if pid else None
    if left.exists() and state in (None, process.GONE):
        return row | {"alive": False, "state": "left", "why": "left the cluster"}
    try:
        async with AdminClient(addr, cluster_id, token, timeout=bound) as client:
            st = await client.request({"op": "status", "followers": True})
    except Exception as exc:  # noqa: BLE001 - every failure is a reason to show
        state = process.state(pid) if pid else None
        why = _why(exc, state, bound)
        reason = run.stop_reason(node_id) if state in (process.GONE, process.ZOMBIE) else None
        row |= {"alive": state not in (process.GONE, process.ZOMBIE) if pid else None,
                "state": {None: "unknown", process.RUNNING: "running", process.STOPPED: "stopped",
                          process.ZOMBIE: "exited", process.GONE: "exited"}[state],
                "why": f"{why}: {reason}" if reason else why, "stopped": reason}
        return row
    row |= {k: st.get(k) for k in FIELDS}
    row |= {"pid": pid or st.get("pid"), "alive": True, "state": "running",
            "age_ms": round((time.monotonic() - began) * 1000)}
    if st.get("abstains"):
        row["why"] = f"abstains: {st['abstains']}"
    elif (links := st.get("links") or {}).get("out_of_range"):
        row["why"] = out_of_range(links)
    if left.exists():
        row["state"] = "leaving"
    return row


def out_of_range(links: dict) -> str:
    """What the why column says of a node whose peers are beyond its radio
    range (rafting/net/link_model.py), e.g. "out of range of 1 (1.18 m), 4
    (1.18 m); range 0.01 m"."""
    far = links["out_of_range"]
    ranges = {links.get("settings", {}).get("range")} if not links.get("settings", {}).get("pair") else set()
    peers = ", ".join(f"{p} ({d:g} m)" for p, d in sorted(far.items(), key=lambda item: int(item[0])))
    return f"out of range of {peers}" + (f"; range {ranges.pop():g} m" if len(ranges) == 1 else "")


def _why(exc: Exception, state: str | None, bound: float) -> str:
    if state == process.GONE:
        return "process gone"
    if state == process.ZOMBIE:
        return "process exited"
    cause = exc.__context__ or exc
    if state == process.STOPPED:
        return f"stopped (SIGSTOP): no answer within {bound:g} s"
    if isinstance(cause, ConnectionRefusedError) or "refused" in str(exc).lower():
        return "connection refused"
    if isinstance(cause, (TimeoutError, asyncio.TimeoutError)) or "timeout" in str(exc).lower():
        return f"timeout: no answer within {bound:g} s"
    if isinstance(cause, HandshakeError):
        return f"refused the handshake: {cause}"
    return str(exc)


def members(rows: list[dict]) -> list[dict]:
    """The rows of nodes that are still part of the cluster (not left)."""
    return [r for r in rows if r["state"] != "left"]


def table(rows: list[dict], bound: float = BOUND_S) -> str:
    cells = [[h for h, _, _, _ in COLUMNS]] + [[f(r) for _, _, _, f in COLUMNS] for r in rows]
    # Each column as wide as its widest cell ("pre-candidate" in a column
    # sized for "follower" pushed every later cell out of line).
    widths = [max(w, *(len(line[i]) for line in cells)) for i, (_, w, _, _) in enumerate(COLUMNS)]
    rights = [right for _, _, right, _ in COLUMNS]
    lines = ["  ".join(_cell(text, w, right) for text, w, right in zip(line, widths, rights)).rstrip()
             for line in cells]
    kept = members(rows)
    answered = [r for r in kept if r.get("role")]
    leaders = sorted({r["leader"] for r in answered if r.get("leader") is not None})
    left = len(rows) - len(kept)
    lines.append(f"{len(answered)}/{len(kept)} nodes answered within {bound:g} s"
                 + (f"; {left} left the cluster" if left else "")
                 + (f"; leader {', '.join(map(str, leaders))}" if leaders else "; no leader known"))
    warning = abstention_warning(answered)
    if warning:
        lines.append(warning)
    return "\n".join(lines)


def abstaining_majority(statuses: list[dict]) -> list[dict]:
    """The statuses (rows of `status`, or the nodes' own status answers: the
    same keys) of the voters that abstain, if no leader is known and they
    are a majority of the voters; else [].  The voters are those of the
    newest configuration among the answers."""
    if not statuses or any(st.get("role") == "leader" for st in statuses):
        return []
    newest = max(statuses, key=lambda st: (st.get("term") or 0, st.get("config_index") or 0))
    voters = set(newest.get("voters") or ())
    abstaining = [st for st in statuses if st.get("lost_tail_term") and st.get("id") in voters]
    return sorted(abstaining, key=lambda st: st["id"]) if len(abstaining) > len(voters) // 2 else []


def abstention_warning(statuses: list[dict]) -> str | None:
    """A loud line when abstention blocks elections (`abstaining_majority`):
    who abstains, why an election cannot (or can hardly) succeed, and the
    way out with its risk."""
    abstaining = abstaining_majority(statuses)
    if not abstaining:
        return None
    ids = ", ".join(str(st["id"]) for st in abstaining)
    way_out = (f"`rafting-cluster forget-lost-tail ID {FORGET_FLAG}` ends one node's abstention (a node that is "
               f"down: `rafting-node ... --forget-lost-tail`); the risk: {RISK}.")
    if all(not st.get("lost_tail_index") for st in abstaining):
        # Storage could not tell how far their logs reached: they grant no vote
        # at all, and only a leader of a later term would end it -- which
        # cannot be elected without their votes.
        return (f"WARNING: no leader, and a majority of the voters abstain (nodes {ids}): they never campaign "
                f"and grant no vote, so no election can succeed and waiting will not end it.  The way out: "
                + way_out)
    return (f"WARNING: no leader, and a majority of the voters abstain (nodes {ids}): they never campaign and "
            f"vote only for a candidate whose log reaches the one they lost; unless some node's does, no "
            f"election can succeed.  If none does, the way out: " + way_out)


def dumps(rows: list[dict]) -> str:
    return json.dumps(rows, indent=2)


def _cell(text: str, width: int, right: bool) -> str:
    return text.rjust(width) if right else text.ljust(width)


def _dash(value) -> str:
    return "-" if value is None else str(value)
