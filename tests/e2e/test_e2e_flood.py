"""A connection flood does not stop a node (rafting/net/transport.py).

Any local process can open sockets to a node's port without the token.
Before the bounds on unauthenticated connections, 400 idle sockets to a node
limited to 256 descriptors used them all up; the next snapshot's open()
failed with EMFILE, was taken for a disk failure, and the node exited.  Now
the node accepts only so many connections that have not authenticated (in
all and per source address), drops them past the handshake deadline, stops
accepting before it eats into the descriptors kept for storage, and on
EMFILE/ENFILE sheds connections instead of failing.
"""

from __future__ import annotations

import asyncio
import errno
import resource
import socket
import subprocess
import time

from cluster.supervisor.launch import node_command
from rafting.net import AdminClient

LIMIT = 256  # soft and hard: raising the soft limit to the hard one cannot help
FLOOD = 400
SOURCES = [f"127.0.0.{i}" for i in range(2, 6)]  # loopback is all of 127/8: four source addresses
HOLD_S = 5.0  # longer than two handshake deadlines


def _start_limited(c, soft: int, hard: int) -> subprocess.Popen:
    """Node 0 of `c` under RLIMIT_NOFILE (soft, hard), registered with `c`
    so that the fixture stops it by its pid."""
    c.node_dir(0).mkdir(parents=True, exist_ok=True)
    with open(c.node_dir(0) / "node.log", "ab") as log:
        node = subprocess.Popen(node_command(c.run, 0), stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard)))
    return c.adopt(0, node)


def _flood(addr) -> list[socket.socket]:
    socks = []
    for n in range(FLOOD):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.bind((SOURCES[n % len(SOURCES)], 0))
        err = s.connect_ex(addr)
        assert err in (0, errno.EINPROGRESS), errno.errorcode.get(err, err)
        socks.append(s)
    return socks


def test_a_flood_of_idle_connections_does_not_stop_a_node_short_of_descriptors(cluster):
    c = cluster(1, raft={"snapshot_entries": 20}, formation={"dt": 0.02})
    node = _start_limited(c, LIMIT, LIMIT)
    c.wait_leader()
    c.wait_until(lambda: c.status(0)["frame"] >= 5, "frames")

    async def during_flood() -> list[dict]:
        seen = []
        async with AdminClient(c.address(0), c.settings.cluster.cluster_id, c.token, timeout=2.0) as admin:
            socks = _flood(c.address(0))
            try:
                end = time.monotonic() + HOLD_S
                while time.monotonic() < end:
                    seen.append(await admin.request({"op": "status"}))
                    await asyncio.sleep(0.2)
            finally:
                for s in socks:
                    s.close()
        return seen

    before = c.status(0)
    seen = asyncio.run(during_flood())
    assert node.poll() is None, f"the node exited ({node.returncode}):\n{c.log_text(0)[-3000:]}"
    assert seen[-1]["frame"] > before["frame"] + 20, "frames stopped during the flood"
    assert seen[-1]["snapshot_index"] > before["snapshot_index"], "no snapshot during the flood"
    after = c.wait_until(lambda: c.status(0, timeout=2.0), "a fresh admin connection after the flood", timeout=20)
    assert after["role"] == "leader"
    text = c.log_text(0)
    assert "storage failed" not in text and "Traceback" not in text, text[-3000:]
    shed = [line for line in text.splitlines() if "shedding connections" in line]
    assert shed, "the flood was never bounded"
    print(f"\nflood of {FLOOD} from {len(SOURCES)} addresses, RLIMIT_NOFILE {LIMIT}: frames "
          f"{before['frame']} -> {seen[-1]['frame']}, snapshot index {before['snapshot_index']} -> "
          f"{seen[-1]['snapshot_index']}; last summary:\n{shed[-1]}")


def test_a_node_raises_its_soft_open_file_limit_to_the_hard_one(cluster):
    c = cluster(1)
    node = _start_limited(c, LIMIT, 4 * LIMIT)
    c.wait_leader()
    with open(f"/proc/{node.pid}/limits") as f:
        soft, hard = next(line for line in f if line.startswith("Max open files")).split()[3:5]
    assert (int(soft), int(hard)) == (4 * LIMIT, 4 * LIMIT)
