"""Issue 16 item 6: a node whose disk fills up (ENOSPC) stops and says why
-- in its log, its events.csv `stop` row and its status.json, as far as the
disk lets it write them -- and after a restart its records are whole again.

The real thing (a tmpfs filled up under a running follower) is
tests/e2e/test_e2e_disk_full.py; here the full disk is /dev/full, or a
storage that raises what DiskStorage raises when a write meets ENOSPC.
"""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import os
from types import SimpleNamespace

import pytest

from cluster.ports import free_base_port
from cluster.testbed.processes import make_settings
from rafting.agent import EXIT_STORAGE, EXIT_STORAGE_FAILED, Agent
from rafting.agent.machine import FormationMachine
from rafting.formation import FormationSettings, Swarm, init_command
from rafting.raft import Entry
from rafting.records import NumberLog, read_events, read_positions, read_rows
from rafting.storage import DiskStorage, StorageError
from rafting.waiters import Waiters

HOST = "127.0.0.1"
FULL = "No space left on device"


def _entries(count: int) -> list[Entry]:
    """An init and `count - 1` steps of a three-agent swarm, as committed entries."""
    settings = FormationSettings()
    swarm = Swarm(settings)
    data = [init_command(range(3), settings=settings)]
    assert swarm.apply(data[0])
    for _ in range(count - 1):
        data.append(swarm.next_step_command())
        assert swarm.apply(data[-1])
    return [Entry(i + 1, 1, data=d) for i, d in enumerate(data)]


def _machine(tmp_path) -> FormationMachine:
    return FormationMachine(0, FormationSettings(), None, tmp_path, SimpleNamespace(is_voter=True), Waiters())


def test_a_frame_a_full_disk_cut_short_is_finished_on_restart_not_left_partial(tmp_path):
    """A voter writes a frame's rows in one write; a full disk cuts it at any
    byte, and the repair on open cuts the torn line -- the frame's first rows
    stay.  The re-applied frame must add the rows the file lacks, or the node's
    positions.csv keeps a frame short of agents in its middle (which check
    reads as the node disagreeing with the run)."""
    entries = _entries(6)
    machine = _machine(tmp_path)
    machine.apply(entries)
    machine.close()
    path = tmp_path / "positions.csv"
    text = path.read_text()
    last = text.rstrip("\n").rsplit("\n", 3)  # the last frame's three rows
    path.write_text(last[0] + "\n" + last[1] + "\n" + last[2][:9])  # its first row, and a torn second
    again = _machine(tmp_path)  # a restart: the log is applied again from the start
    again.apply(entries)
    again.close()
    assert path.read_text() == text


def test_a_machine_that_finished_its_frames_writes_no_frame_twice_on_restart(tmp_path):
    """...while applied.csv gets its restart row and every entry applied
    again after it (rafting/agent/machine.py), for check to compare."""
    entries = _entries(6)
    machine = _machine(tmp_path)
    machine.apply(entries)
    machine.close()
    before = (tmp_path / "positions.csv").read_text(), (tmp_path / "applied.csv").read_text()
    again = _machine(tmp_path)
    again.apply(entries + _entries(7)[6:])
    again.close()
    rows = list(read_positions(tmp_path / "positions.csv"))
    assert (tmp_path / "positions.csv").read_text().startswith(before[0]) and len(rows) == 3 * 7
    applied = [(r["index"], r["kind"]) for r in read_rows(tmp_path / "applied.csv")]
    assert (tmp_path / "applied.csv").read_text().startswith(before[1])
    assert applied[6] == ("0", "restart") and [i for i, _ in applied[7:]] == [str(i) for i in range(1, 8)]


def _run(agent: Agent, timeout: float = 15.0) -> int:
    async def main() -> int:
        return await asyncio.wait_for(agent.run(), timeout)
    return asyncio.run(main())


def _full_disk_after(monkeypatch, appends: int) -> None:
    """DiskStorage's append meets ENOSPC after `appends` calls, and raises
    as it does then: a StorageError whose cause is the OSError."""
    real, calls = DiskStorage.append, [0]

    def append(self, entries):
        calls[0] += 1
        if calls[0] > appends:
            raise StorageError(f"{self.directory}: append failed: [Errno 28] {FULL}") from \
                OSError(errno.ENOSPC, FULL)
        return real(self, entries)
    monkeypatch.setattr(DiskStorage, "append", append)


@pytest.mark.timeout(30)
def test_a_node_whose_disk_is_full_says_why_it_stopped_in_its_events_and_status_json(tmp_path, caplog,
                                                                                      monkeypatch):
    settings = make_settings(1, free_base_port(HOST, 1), formation={"dt": 0.05})
    _full_disk_after(monkeypatch, 5)
    agent = Agent(0, settings, tmp_path / "node0", token="t0ken")
    with caplog.at_level(logging.CRITICAL, logger="rafting.agent"):
        code = _run(agent)
    assert code == EXIT_STORAGE_FAILED
    assert any("disk full" in r.getMessage() and FULL in r.getMessage() for r in caplog.records), caplog.text
    stop = read_events(tmp_path / "node0" / "events.csv")[-1]
    assert stop.type == "stop" and stop.detail == f"exit code {EXIT_STORAGE_FAILED}: disk full: {FULL}"
    status = json.loads((tmp_path / "node0" / "status.json").read_text())
    assert status["stopped"] == f"disk full: {FULL}" and status["why"] == status["stopped"]
    assert status["pid"] == os.getpid() and status["exit_code"] == EXIT_STORAGE_FAILED


def _positions_full_after(monkeypatch, frames: int) -> None:
    """positions.csv's disk fills up after `frames` frames: from then on its
    writes go to /dev/full, which answers every write with ENOSPC."""
    real, calls = NumberLog.write_many, [0]

    def write_many(self, rows):
        calls[0] += 1
        if calls[0] == frames + 1:
            self._file.close()
            self._file = open("/dev/full", "a", encoding="utf-8", newline="")
        return real(self, rows)
    monkeypatch.setattr(NumberLog, "write_many", write_many)


@pytest.mark.timeout(30)
def test_a_node_whose_records_cannot_be_written_stops_as_on_a_storage_failure_and_never_crashes(
        tmp_path, caplog, monkeypatch):
    """The records are on the same disk as the log, and fill up with it:
    positions.csv refusing a write used to stop the node as 'processing a
    Ready failed' (exit 5), and then a traceback out of shutdown when the
    file would not close (exit 1).  Now it is a storage failure, with the
    reason, and the node exits cleanly."""
    settings = make_settings(1, free_base_port(HOST, 1), formation={"dt": 0.05})
    _positions_full_after(monkeypatch, 5)
    agent = Agent(0, settings, tmp_path / "node0", token="t0ken")
    with caplog.at_level(logging.WARNING):
        code = _run(agent)
    assert code == EXIT_STORAGE_FAILED, caplog.text
    assert any(f"storage failed, stopping rather than carrying on: disk full: {FULL}" in r.getMessage()
               for r in caplog.records), caplog.text
    assert not any(r.exc_info for r in caplog.records), caplog.text
    stop = read_events(tmp_path / "node0" / "events.csv")[-1]
    assert stop.type == "stop" and stop.detail == f"exit code {EXIT_STORAGE_FAILED}: disk full: {FULL}"


@pytest.mark.timeout(30)
def test_a_node_whose_disk_is_full_from_the_start_says_so_and_exits_cleanly(tmp_path, caplog):
    """Not even its first record can be written: it cannot start, says why,
    and exits with EXIT_STORAGE (no traceback)."""
    settings = make_settings(1, free_base_port(HOST, 1))
    node_dir = tmp_path / "node0"
    node_dir.mkdir()
    (node_dir / "applied.csv").symlink_to("/dev/full")
    agent = Agent(0, settings, node_dir, token="t0ken")
    with caplog.at_level(logging.ERROR):
        code = _run(agent)
    assert code == EXIT_STORAGE, caplog.text
    assert any(f"cannot open storage (disk full: {FULL})" in r.getMessage() for r in caplog.records), caplog.text
    DiskStorage.open(node_dir / "raft").close()  # its lock was given back
