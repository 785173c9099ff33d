"""End to end: real `rafting-node` processes on loopback, real sockets, real disks.

Each test starts its own small cluster in tmp_path (cluster/testbed/processes.py) and
stops every process it started, by pid.  What is checked is behaviour, never
speed: every wait is a poll against a generous deadline.

Here are the tests whose point is the process: a kill -9 of the leader
only pauses frame time (no frame skipped or repeated) and the restarted
node recovers from its own disk and catches up; SIGTERM stops a node with
exit code 0; a busy port and a log corrupt in the middle make it exit,
non-zero, with a clear message.  What needs no process of its own -- one
leader and the numpy reference replayed exactly, a proposal with `wait`
on a lone node, a wrong token and garbage on the ports -- runs in-process
(tests/inprocess/test_inprocess_agent.py).  The properties are the
design's (../../../shared/DESIGN.md), read by tests/node_files.py.
"""

from __future__ import annotations

import re
import signal
import socket
import struct
from pathlib import Path

from rafting.storage.framing import HEADER_SIZE
from tests.node_files import FAST, assert_contiguous, assert_logs_agree, assert_matches_reference, frame_of, \
    frames_of, leaders_by_term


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
