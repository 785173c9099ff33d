"""End to end: real `rafting-node` processes on loopback, real sockets, real disks.

Each test starts its own small cluster in tmp_path (cluster/testbed/processes.py) and
stops every process it started, by pid.  What is checked is behaviour, never
speed: every wait is a poll against a generous deadline.

The properties are the design's (../../../shared/DESIGN.md): every node
applies the same entries in the same order (state-machine safety, §5.4.3),
fault-free frames equal the in-process numpy reference bit for bit, a crash
of the leader only pauses frame time (no frame skipped or repeated), a
restarted node recovers from its own disk and catches up, and bad input --
a wrong token, garbage on a port, a busy port, a corrupt log -- gets a clear
refusal rather than a crash or a silent loss.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import socket
import struct
from collections import defaultdict
from pathlib import Path

import pytest

from rafting.formation import initial_positions
from rafting.formation.reference import integrate
from rafting.net.connection import dial
from rafting.net.errors import NetError
from rafting.net.handshake import ROLE_ADMIN, ROLE_PEER
from rafting.storage.framing import HEADER_SIZE
from cluster.testbed.processes import Cluster

FAST = {"dt": 0.05}  # frames twice as often as the default; k·dt stays small


# --- reading what the nodes wrote -----------------------------------------------------


def applied_entries(c: Cluster, node: int) -> dict[int, tuple[str, str, str]]:
    """index -> (term, kind, digest), asserting none is missing and none
    appears twice -- but after a restart row (rafting/records), where the
    node writes what it applies again, which must be what it applied before."""
    out: dict[int, tuple[str, str, str]] = {}
    expected = 1
    for r in c.rows(node, "applied.csv"):
        index, row = int(r["index"]), (r["term"], r["kind"], r["digest"])
        if r["kind"] == "restart":
            expected = index + 1
            continue
        assert index == expected, f"node {node}: applied.csv has index {index} where {expected} was due"
        assert out.setdefault(index, row) == row, \
            f"node {node} applied {row} at {index} after a restart, {out[index]} before"
        expected += 1
    assert sorted(out) == list(range(1, len(out) + 1)), f"node {node}: applied.csv indexes are not 1, 2, ..."
    return out


def frames_of(c: Cluster, node: int) -> tuple[list[int], dict[int, list[tuple[float, float]]]]:
    """The frames of positions.csv in file order (one per frame, however many
    agents) and each frame's positions, agent by agent, as parsed floats."""
    order: list[int] = []
    positions: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for r in c.rows(node, "positions.csv"):
        f = int(r["frame"])
        if not order or order[-1] != f:
            order.append(f)
        positions[f].append((int(r["agent"]), float(r["x"]), float(r["y"])))
    return order, {f: [(x, y) for _, x, y in sorted(rows)] for f, rows in positions.items()}


def assert_contiguous(frames: list[int], node: int) -> None:
    assert frames, f"node {node} wrote no frames"
    assert frames == list(range(frames[0], frames[0] + len(frames))), \
        f"node {node}: frames not contiguous: {[(a, b) for a, b in zip(frames, frames[1:]) if b != a + 1][:5]}"


def assert_logs_agree(c: Cluster, nodes: list[int]) -> dict[int, tuple[str, str, str]]:
    """Same index -> same term, kind and digest on every node; returns the union."""
    union: dict[int, tuple[str, str, str]] = {}
    for n in nodes:
        for index, row in applied_entries(c, n).items():
            assert union.setdefault(index, row) == row, f"node {n} applied {row} at {index}, another {union[index]}"
    return union


def assert_matches_reference(c: Cluster, positions: dict[int, list[tuple[float, float]]]) -> None:
    form = c.settings.formation
    last = max(positions)
    ref = integrate(form, initial_positions(form, c.ids), last)
    for f, rows in positions.items():
        expected = [(float(x), float(y)) for x, y in ref[f]]
        assert rows == expected, f"frame {f}: {rows} != reference {expected}"


def leaders_by_term(c: Cluster, nodes: list[int]) -> dict[int, set[int]]:
    out: dict[int, set[int]] = defaultdict(set)
    for n in nodes:
        for r in c.rows(n, "events.csv"):
            if r["type"] == "leader":
                out[int(r["term"])].add(int(r["node"]))
    return out


def frame_of(c: Cluster, node: int) -> int:
    return c.status(node)["frame"]


# --- the tests ----------------------------------------------------------------------------


def test_three_nodes_elect_one_leader_and_replay_the_reference_exactly(cluster):
    c = cluster(3, cluster={"frames": 30}, formation=FAST)
    c.start()
    leader = c.wait_leader()

    def done():
        st = c.statuses()
        return len(st) == 3 and all(s["frame"] == 30 and s["applied"] == st[leader]["commit"] for s in st.values())

    c.wait_until(done, "every node at frame 30 with everything applied", timeout=30)
    st = c.statuses()
    assert [i for i, s in st.items() if s["role"] == "leader"] == [leader]
    assert {s["leader"] for s in st.values()} == {leader}
    assert c.stop() == [] and [c.procs[i].returncode for i in c.ids] == [0, 0, 0]  # SIGTERM sufficed, cleanly

    for term, who in leaders_by_term(c, c.ids).items():
        assert len(who) == 1, f"two leaders in term {term}: {who}"
    union = assert_logs_agree(c, c.ids)
    assert all(len(applied_entries(c, n)) == len(union) for n in c.ids)
    views = [frames_of(c, n) for n in c.ids]
    for n, (order, _) in zip(c.ids, views):
        assert order == list(range(31)), f"node {n} wrote frames {order}"
    assert all(v[1] == views[0][1] for v in views), "nodes disagree on positions"
    assert_matches_reference(c, views[0][1])


def test_leader_kill9_fails_over_and_the_restarted_node_catches_up(cluster):
    c = cluster(3, formation=FAST)
    c.start()
    old = c.wait_leader()
    c.wait_until(lambda: frame_of(c, old) >= 10, "frame 10", timeout=20)
    at_kill = frame_of(c, old)
    c.kill(old, signal.SIGKILL)
    assert c.wait_exit(old) == -signal.SIGKILL
    survivors = [i for i in c.ids if i != old]

    new = c.wait_leader(survivors, exclude=[old])
    c.wait_until(lambda: frame_of(c, new) >= at_kill + 10, "frames to go on under the new leader", timeout=20)
    assert c.status(new)["term"] > 1

    c.start_node(old)
    target = c.status(new)["applied"]
    c.wait_until(lambda: c.status(old)["applied"] >= target, f"the restarted node to reach index {target}", 20)
    back = c.status(old)
    assert back["role"] == "follower" and back["leader"] == new
    recovered = re.findall(r"recovered term (\d+), vote \S+, snapshot through (\d+), entries \d+\.\.(\d+)",
                           c.log_text(old))
    assert len(recovered) == 2 and int(recovered[1][0]) >= 1 and int(recovered[1][2]) >= 10, recovered
    assert c.stop() == [] and [c.procs[i].returncode for i in c.ids] == [0, 0, 0]

    assert_logs_agree(c, c.ids)  # also: no duplicate index, none missing, on every node
    for n in c.ids:
        order, positions = frames_of(c, n)
        assert order[0] == 0
        assert_contiguous(order, n)  # no gap, no repeat: not across the failover, not across the restart
        assert_matches_reference(c, positions)  # a crash pauses frame time, never bends the trajectory
    for term, who in leaders_by_term(c, c.ids).items():
        assert len(who) == 1, f"two leaders in term {term}: {who}"


def test_a_proposal_with_wait_is_answered_once_applied_even_on_a_lone_node(cluster):
    c = cluster(1, cluster={"frames": 1})
    c.start()
    c.wait_leader()
    answer = c.request(0, {"op": "propose", "data": b"not a command", "wait": True, "timeout": 10.0}, timeout=15)
    assert "error" not in answer, answer
    assert c.status(0)["applied"] >= answer["index"]
    row = {int(r["index"]): r for r in c.rows(0, "applied.csv")}[answer["index"]]
    assert (int(row["term"]), row["kind"]) == (answer["term"], "invalid")  # applied, and refused by the swarm


def test_sigterm_stops_a_node_cleanly(cluster):
    c = cluster(3)
    c.start()
    leader = c.wait_leader()
    c.kill(leader, signal.SIGTERM)
    assert c.wait_exit(leader) == 0
    last = c.rows(leader, "events.csv")[-1]
    assert (last["type"], last["detail"]) == ("stop", "exit code 0")
    assert "Traceback" not in c.log_text(leader)
    c.wait_leader([i for i in c.ids if i != leader], exclude=[leader])


def test_wrong_token_is_refused_and_garbage_does_not_stop_a_node(cluster):
    c = cluster(3)
    c.start()
    leader = c.wait_leader()
    host, port = c.address(leader)

    with pytest.raises(NetError, match="token|auth|mac|proof|refused|reject"):
        c.request(leader, {"op": "status"}, token="not-the-token")
    assert c.status(leader)["role"] == "leader"  # the right token is still served
    follower = next(i for i in c.ids if i != leader)
    # The follower may still be starting (wait_leader needs only a quorum).
    c.wait_until(lambda: c.status(follower)["leader"] == leader, f"node {follower} to know the leader")
    refused = c.request(follower, {"op": "propose", "data": b"x", "wait": True})
    assert refused.get("leader") == leader and "leader" in refused["error"], refused

    def send(data: bytes) -> None:
        with socket.create_connection((host, port), timeout=2) as s:
            s.sendall(data)
            s.shutdown(socket.SHUT_WR)
            s.settimeout(2)
            try:
                while s.recv(4096):  # until the node hangs up
                    pass
            except (TimeoutError, ConnectionResetError):
                pass

    send(os.urandom(4096))
    send(struct.pack(">I", 0xFFFFFFF0) + b"x" * 100)  # a frame "of 4 GiB"
    send(struct.pack(">I", 20) + b"\x81\xa4type\xa5hello")  # a truncated handshake
    send(b"")  # connect and hang up
    for peer in c.ids:
        if peer != leader:
            other = c.address(peer)
            with socket.create_connection(other, timeout=2) as s:
                s.sendall(b"GET / HTTP/1.0\r\n\r\n" * 10)

    # ... and garbage after a good handshake: a peer's undecodable message, an admin's non-map.
    for role, node_id, payload in ((ROLE_PEER, 99, b"\xc1not msgpack"), (ROLE_ADMIN, None, b"\x93\x01\x02\x03")):
        assert asyncio.run(_send_authenticated(c, leader, role, node_id, payload)) is None, role

    frame = c.status(leader)["frame"]
    c.wait_until(lambda: frame_of(c, leader) > frame, "frames to go on")
    st = c.statuses()
    assert len(st) == 3 and all(c.running(i) for i in c.ids)
    assert all(s["leader"] == leader for s in st.values())
    assert "Traceback" not in c.log_text(leader)


async def _send_authenticated(c: Cluster, node: int, role: str, node_id: int | None, payload: bytes) -> bytes | None:
    """Handshake with the right token, send one frame; what comes back before the node hangs up."""
    conn, _ = await dial(c.address(node), cluster_id=c.settings.cluster.cluster_id, token=c.token,
                         role=role, node_id=node_id)
    try:
        conn.write_frame(payload)
        await conn.drain()
        async with asyncio.timeout(5):
            return await conn.read_frame()
    finally:
        conn.abort()


def test_a_busy_port_makes_the_node_exit_with_a_clear_message(cluster):
    c = cluster(1)
    host, port = c.address(0)
    with socket.socket() as blocker:
        blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # past an earlier test's TIME_WAIT
        blocker.bind((host, port))
        blocker.listen()
        c.start_node(0)
        code = c.wait_exit(0, timeout=15)
    assert code != 0
    text = c.log_text(0)
    assert f"{host}:{port}" in text and "in use" in text, text


def _flip_a_middle_record(segment: Path) -> int:
    """Flip one payload byte of the record in the middle; return its offset."""
    data = bytearray(segment.read_bytes())
    offsets, at = [], 0
    while at < len(data):
        offsets.append(at)
        (length,) = struct.unpack_from("<I", data, at)
        at += HEADER_SIZE + length
    assert len(offsets) >= 3, f"{segment} holds only {len(offsets)} records"
    middle = offsets[len(offsets) // 2]
    data[middle + HEADER_SIZE + 2] ^= 0xFF
    segment.write_bytes(bytes(data))
    return middle


def test_a_log_corrupt_in_the_middle_is_refused_at_start(cluster):
    c = cluster(1, cluster={"frames": 10}, formation=FAST)
    c.start()
    c.wait_leader()
    c.wait_until(lambda: frame_of(c, 0) >= 10, "frame 10", timeout=20)
    c.kill(0, signal.SIGTERM)
    assert c.wait_exit(0) == 0
    segments = sorted((c.node_dir(0) / "raft" / "log").glob("*.seg"))
    assert segments
    offset = _flip_a_middle_record(segments[0])

    c.start_node(0)
    code = c.wait_exit(0, timeout=15)
    assert code != 0
    text = c.log_text(0)
    assert str(segments[0]) in text and "corrupt" in text and f"offset {offset}" in text, text
