"""Issue 16 item 6: a node whose disk fills up (ENOSPC) stops and says why
-- in its log, its events.csv `stop` row and its status.json, as far as the
disk lets it write them -- and after a restart its records are whole again.

The real thing (a tmpfs filled up under a running follower) is
tests/e2e/test_e2e_disk_full.py; here the full disk is /dev/full, or a
storage that raises what DiskStorage raises when a write meets ENOSPC.
"""

from __future__ import annotations

from types import SimpleNamespace

from rafting.agent.machine import FormationMachine
from rafting.formation import FormationSettings, Swarm, init_command
from rafting.raft import Entry
from rafting.records import read_positions, read_rows
from rafting.waiters import Waiters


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


def test_a_machine_that_finished_its_frames_writes_nothing_twice_on_restart(tmp_path):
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
    assert [r["index"] for r in read_rows(tmp_path / "applied.csv")] == [str(i) for i in range(1, 8)]
