"""Issue 16 item 6 over real processes: a follower whose disk fills up
(ENOSPC) stops and says why, the other two go on framing, and once space is
back a restart catches it up -- and the run's records stay whole, so
`check` passes (a torn applied.csv line used to be read as the nodes
disagreeing at that index).

The follower's data directory is a small tmpfs the test mounts (root only;
skipped with the reason otherwise) and removes at the end, whatever happens.
Its node.log stays on the test's own disk, as a journal would, so that what
the node says when its disk is full can be read whatever else it could not
write.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import time

import pytest

from cluster.record.check import check, passed
from cluster.testbed.processes import cli
from rafting.agent import EXIT_STORAGE_FAILED

FAST = {"dt": 0.05}
DISK = "2m"  # the tmpfs's size: a few seconds of a node's log and records
CHUNK = 64 * 1024
REASON = "disk full: No space left on device"


@pytest.fixture
def small_disk(tmp_path):
    """A DISK-sized tmpfs mounted at tmp_path/disk, unmounted and removed after the test."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    where = tmp_path / "disk"
    where.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK}", "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip() or done.returncode}")
    try:
        yield where
    finally:
        # The cluster fixture's teardown has stopped every node by now (this
        # fixture was set up first); a lazy unmount all the same, should a
        # file still be open, so the mount never outlives the test.
        if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)
        where.rmdir()


def _fill(path) -> int:
    """Write `path` until the disk is full; the bytes written."""
    written = 0
    with open(path, "wb", buffering=0) as f:
        try:
            while True:
                written += f.write(b"\0" * CHUNK)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
    return written


@pytest.mark.timeout(120)
def test_a_follower_whose_disk_fills_stops_with_the_reason_and_catches_up_once_space_is_back(small_disk, cluster,
                                                                                               tmp_path):
    c = cluster(3, formation=FAST)
    c.start([0, 1])  # two of three elect a leader; node 2 then starts as a follower
    leader = c.wait_leader(timeout=20)
    victim = 2
    # Node 2's directory on the small disk, made before it starts; its log on ours.
    (small_disk / str(victim)).mkdir()
    c.node_dir(victim).symlink_to(small_disk / str(victim), target_is_directory=True)
    (small_disk / str(victim) / "node.log").symlink_to(tmp_path / f"node{victim}.log")
    c.start_node(victim)
    c.wait_until(lambda: c.status(victim)["applied"] > 20, "node 2 to apply entries", timeout=20)

    # A fault of the test's, recorded as the supervisor records its own: check
    # then reads node 2's exit 4 as what the run did to it, not as a crash.
    c.record("simulate failure", victim, "its disk filled up (by the test)")
    filled = _fill(small_disk / "filler")
    code = c.wait_exit(victim, timeout=20)
    log = c.log_text(victim)
    assert code == EXIT_STORAGE_FAILED, log[-3000:]
    assert "No space left on device" in log and "disk full" in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]

    before = c.status(leader)["commit"]
    c.wait_until(lambda: c.status(leader)["commit"] >= before + 20, "the others to go on framing", timeout=10)

    # status.json was written at start, so the reason fits over it in place.
    status = json.loads((c.node_dir(victim) / "status.json").read_text())
    assert status["stopped"] == REASON and status["exit_code"] == EXIT_STORAGE_FAILED, status
    peers = ",".join(f"{i}={':'.join(map(str, c.address(i)))}" for i in c.ids)  # no supervisor to ask
    shown = json.loads(cli("status", "--json", "--run-dir", c.run.path, "--peers", peers).stdout)
    (row,) = [r for r in shown if r["id"] == victim]
    assert row["why"] == f"process gone: {REASON}", row
    events = (c.node_dir(victim) / "events.csv").read_text()
    stop_rows = [line for line in events.splitlines() if ",stop," in line]
    # An append: written if the file's last page had room -- what it could.
    assert not stop_rows or REASON in stop_rows[-1], stop_rows

    (small_disk / "filler").unlink()
    restarted = time.monotonic()
    c.start_node(victim)
    target = c.status(leader)["commit"]
    c.wait_until(lambda: c.status(victim)["applied"] >= target,
                 f"node 2 to apply the leader's commit {target} after its restart", timeout=15)
    caught_up = time.monotonic() - restarted
    cut = [line.split("rafting.records: ")[-1] for line in c.log_text(victim).splitlines() if "torn last line" in line]
    print(f"\nfilled {filled} bytes; node 2 exited {code}; stop row written: {bool(stop_rows)}; status.json: "
          f"{'whole' if 'progress' in status else 'its main fields'}; "
          f"caught up {caught_up:.2f} s after its restart (commit {target}); torn lines cut: {cut or 'none'}")
    c.wait_until(lambda: c.status(leader)["commit"] >= target + 20, "a few more frames", timeout=10)
    assert c.stop() == []
    verdicts = check(c.run)
    assert passed(verdicts), "\n".join(v.line for v in verdicts)
    assert not [v for v in verdicts if v.result == "note"], "torn lines left in the records"
