"""In-process (cluster/testbed/inprocess.py): real agent nodes on one event
loop over real loopback TCP and real disks -- the tests of
tests/e2e/test_e2e_agent.py whose point is not the process.

The properties are the design's (../../../shared/DESIGN.md): every node
applies the same entries in the same order (state-machine safety, §5.4.3),
fault-free frames equal the in-process numpy reference bit for bit, and bad
input -- a wrong token, garbage on a port -- gets a clear refusal rather
than a crash.  What is checked is behaviour, never speed: every wait is a
poll against a generous deadline.
"""

from __future__ import annotations

import asyncio
import os
import socket
import struct

import pytest

from cluster.testbed.inprocess import InProcessCluster
from rafting.net.connection import dial
from rafting.net.errors import NetError
from rafting.net.handshake import ROLE_ADMIN, ROLE_PEER
from tests.node_files import FAST, applied_entries, assert_logs_agree, assert_matches_reference, frame_of, \
    frames_of, leaders_by_term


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
    assert c.stop() == [] and [c.exit_code(i) for i in c.ids] == [0, 0, 0]  # a stop sufficed, cleanly

    for term, who in leaders_by_term(c, c.ids).items():
        assert len(who) == 1, f"two leaders in term {term}: {who}"
    union = assert_logs_agree(c, c.ids)
    assert all(len(applied_entries(c, n)) == len(union) for n in c.ids)
    views = [frames_of(c, n) for n in c.ids]
    for n, (order, _) in zip(c.ids, views):
        assert order == list(range(31)), f"node {n} wrote frames {order}"
    assert all(v[1] == views[0][1] for v in views), "nodes disagree on positions"
    assert_matches_reference(c, views[0][1])


def test_a_proposal_with_wait_is_answered_once_applied_even_on_a_lone_node(cluster):
    c = cluster(1, cluster={"frames": 1})
    c.start()
    c.wait_leader()
    answer = c.request(0, {"op": "propose", "data": b"not a command", "wait": True, "timeout": 10.0}, timeout=15)
    assert "error" not in answer, answer
    assert c.status(0)["applied"] >= answer["index"]
    row = {int(r["index"]): r for r in c.rows(0, "applied.csv")}[answer["index"]]
    assert (int(row["term"]), row["kind"]) == (answer["term"], "invalid")  # applied, and refused by the swarm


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


async def _send_authenticated(c: InProcessCluster, node: int, role: str, node_id: int | None,
                              payload: bytes) -> bytes | None:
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
