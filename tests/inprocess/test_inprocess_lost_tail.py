"""Issue 9 items 1 and 7 over real sockets and disks (in-process nodes,
cluster/testbed/inprocess.py): a follower crashed (its files closed where
they stood, as a SIGKILL leaves them) whose newest segment then loses its
last record -- cut short, one bit flipped, its last 512 bytes zeroed --
restarts, repairs its log, and is
brought back by the leader (which used to ignore its rejections below the
match index it believed: the follower stayed at its cut-down log for good).
Every record here was synced, so the follower also abstains from elections
until it holds the leader's log through what it had synced
(rafting/raft/lost_tail.py)."""

from __future__ import annotations

import time

import pytest

from cluster.record.check import check, passed

FAST = {"dt": 0.05}
CATCH_UP_S = 5.0


def _damage(segment, how: str) -> str:
    data = bytearray(segment.read_bytes())
    if how == "cut":
        cut = 1 + (len(data) * 7919) % 64  # 1..64 bytes, varied by the file
        data = data[:-cut]
        what = f"cut {cut} bytes"
    elif how == "flip":
        data[-3] ^= 0x20  # a bit of the last record's payload
        what = "flipped one bit"
    else:
        data[-512:] = bytes(min(512, len(data)))
        what = "zeroed the last 512 bytes"
    segment.write_bytes(bytes(data))
    return what


@pytest.mark.timeout(180)
def test_a_follower_that_lost_its_last_synced_record_catches_up_within_5_s(cluster):
    c = cluster(5, formation=FAST)
    c.start()
    leader = c.wait_leader()
    victim = next(i for i in c.ids if i != leader)
    timings = []
    for how in ("cut", "flip", "zero512"):
        c.wait_until(lambda: c.status(leader)["commit"] > 0, "a commit", timeout=20)
        in_step = c.status(leader)["commit"]
        c.wait_until(lambda: c.status(victim)["applied"] >= in_step, "the follower to be in step", timeout=20)
        c.crash(victim)
        assert c.exit_code(victim) is None  # crashed: it never stopped by itself
        segment = sorted((c.node_dir(victim) / "raft" / "log").glob("*.seg"))[-1]
        what = _damage(segment, how)
        began = time.monotonic()
        c.start_node(victim)
        target = c.status(leader)["commit"]
        c.wait_until(lambda: c.status(victim)["applied"] >= target,
                     f"node {victim} ({what}) to apply the leader's commit {target}", timeout=CATCH_UP_S)
        timings.append((how, time.monotonic() - began))
        assert c.leader() == leader  # no election was needed
        # It abstained, and stops once it holds the leader's log through
        # what it had synced (issue 16 item 2: it used to abstain for as
        # long as this leader lived).
        c.wait_until(lambda: c.status(victim)["lost_tail_term"] == 0,
                     f"node {victim} to stop abstaining", timeout=CATCH_UP_S)
    print("catch-up after restart:", ", ".join(f"{how} {s:.2f} s" for how, s in timings))
    log = c.log_text(victim)
    assert log.count("synced records damaged") == 3, log
    # The leader says so when the follower's answer shows it holds less than it
    # had acknowledged; a crash between the fsync and the acknowledgement
    # leaves nothing to say (the leader never counted the lost record).
    rows = [row for row in (c.node_dir(leader) / "events.csv").read_text().splitlines() if ",lost-tail," in row]
    assert len(rows) <= 3 and all(f",lost-tail,{victim}," in row for row in rows), rows
    assert c.stop() == []
    verdicts = check(c.run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)
