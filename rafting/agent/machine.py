"""The agent's state machine (rafting/interfaces.py `StateMachine`): the
replicated `Swarm` fed by committed entries (rafting/formation/swarm.py),
and the rows each application leaves behind.

Every node writes what it applies to `applied.csv` (index, term, kind and
the swarm's digest after it, one row per entry) and each frame it sees to
`positions.csv`.  A node that restarts re-applies its log from its
snapshot.  Its applied.csv then gets a restart row (rafting/records
`restart_row`: the snapshot's index and term, 0 without one, and the digest
of the state it starts from) and every entry it applies from there on, those
it applied before the restart too: a node that applies a different entry at
an index after a restart -- a lost log tail overwritten, say -- is then seen
by `rafting-cluster check`, not hidden behind the row it wrote before.  Its
positions.csv gets no frame twice (`CsvLog.last_key`; the digests in
applied.csv cover the positions), and a frame a full disk cut short is
finished (`_finish_last_frame`).
A node whose copy of a user's law differs from the swarm's (the fingerprint
in init) raises LawMismatch instead of applying: its node stops.
Proposals waiting for their entry (rafting/waiters.py) learn here that it
was applied -- or skipped by a snapshot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from rafting.formation import FormationSettings, LawMismatch, Swarm
from rafting.formation.models import model
from rafting.raft import Entry, EntryKind, RaftNode, Snapshot
from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, CsvLog, NumberLog, restart_row
from rafting.waiters import Waiters


class FormationMachine:
    def __init__(self, node_id: int, settings: FormationSettings, snapshot: Snapshot | None, data_dir: Path,
                 raft: RaftNode, waiters: Waiters) -> None:
        self.id = node_id
        self._raft = raft
        self._waiters = waiters
        self.swarm = Swarm.restore(snapshot.data) if snapshot and snapshot.data else Swarm(settings)
        self.applied_csv = CsvLog(data_dir / "applied.csv", APPLIED_FIELDS)
        # positions.csv keeps its columns and gains the model's extra state (vx, vy or theta) after them.
        columns = POSITION_FIELDS + tuple(model(self.swarm.settings.dynamics).COLUMNS)
        self.positions_csv = NumberLog(data_dir / "positions.csv", columns)
        if self.applied_csv.last_key() is not None:  # a restart: mark where the re-applied rows begin
            meta = snapshot.meta if snapshot is not None else None
            self.applied_csv.write(restart_row(meta.last_included_index if meta else 0,
                                               meta.last_included_term if meta else 0, self.swarm.digest()))
        self._frame_written = self.positions_csv.last_key()
        # The agents of the last frame in the file: all of them, unless a
        # full disk cut its write short -- then the re-applied frame finishes it.
        self._last_frame_agents = {row[1] for row in self.positions_csv.last_group()}
        self.on_frame: Callable[[int], None] = lambda frame: None  # a frame was written (frame pacing listens)

    def apply(self, entries: Sequence[Entry]) -> None:
        swarm, rows = self.swarm, []
        for entry in entries:
            outcome = None
            if entry.kind is EntryKind.NORMAL:
                before = swarm.frame
                outcome = swarm.apply(entry.data)
                if swarm.halted:
                    # No row for this entry: what this node holds is not what the others do.
                    if rows:
                        self.applied_csv.write_many(rows)
                    raise LawMismatch(swarm.halted)
                if outcome.applied and (swarm.frame != before or outcome.kind == "init"):
                    self._write_frame()
            kind = outcome.kind if outcome is not None else entry.kind.name.lower()
            rows.append((entry.index, entry.term, kind, swarm.digest()))
            self._waiters.applied(entry.index, entry.term)
        if rows:
            self.applied_csv.write_many(rows)

    def check_law(self) -> None:
        """LawMismatch if this node's copy of the user's law is not the swarm's
        (swarm.py `halted`): the node must stop, not apply another entry."""
        if self.swarm.halted:
            raise LawMismatch(self.swarm.halted)

    def restore(self, snapshot: Snapshot) -> None:
        self.swarm = Swarm.restore(snapshot.data)
        self._waiters.skipped_through(snapshot.meta.last_included_index, snapshot.meta.last_included_term)

    def snapshot(self) -> bytes:
        return self.swarm.snapshot()

    def _write_frame(self) -> None:
        frame = self.swarm.frame
        # A voter writes the whole swarm; a learner -- most nodes of a large
        # swarm -- only its own agent (applied.csv's digests still compare whole
        # states): writing every agent on every node made the CSV the largest
        # cost per frame, N^2 rows a frame for the machine.
        own = not self._raft.is_voter and self.id in self.swarm.agents
        if self._frame_written is not None and frame <= self._frame_written:
            if frame == self._frame_written and self._last_frame_agents:
                self._finish_last_frame(self.swarm.rows(only=self.id if own else None))
            return  # written before a restart
        self.positions_csv.write_many(self.swarm.rows(only=self.id if own else None))
        self._frame_written, self._last_frame_agents = frame, set()
        self.on_frame(frame)

    def _finish_last_frame(self, rows: list[tuple]) -> None:
        """The rows of the last frame written before a restart that its file
        lacks: a write the full disk cut short holds the frame's first rows
        only (its torn line cut on open), and the frame was not snapshotted
        (the failed write stopped that Ready), so it is re-applied here."""
        written, self._last_frame_agents = self._last_frame_agents, set()
        missing = [r for r in rows if str(r[1]) not in written]
        if missing:
            self.positions_csv.write_many(missing)

    def close(self) -> None:
        self.applied_csv.close()
        self.positions_csv.close()
