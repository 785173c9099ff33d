"""A run's record, read once: what every process of a finished run wrote.

`Run.load(path)` opens a run directory (cluster/rundir.py) and hands it to
whoever makes something of it -- the merged timeline and the event table
(cluster/record/events.py), the committed trajectory (cluster/record/trajectory.py), the
summary (cluster/record/summary.py), the verdict (cluster/record/check.py), a scenario's
expectations (cluster/scenario.py) and the figures (cluster/record/plots.py).
Each file is read at most once, when first asked for, and parsed into the
rows of rafting/records; so `rafting-cluster run`, which merges,
summarizes, draws, prints the table and judges, reads each file once
instead of once per step.

A Run is a RunDir (every path and helper of the directory is there) and a
picture of its files as they were when first read: it is for finished runs.
What it writes itself (the merged events.csv, positions.csv) it keeps in
step; for files changed by anyone else, load the run again.
"""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path

from cluster.record import events as timeline
from cluster.record import model_state
from cluster.record import trajectory as merging
from cluster.record.trajectory import NodeView
from cluster.rundir import RunDir
from rafting.records import AppliedRow, Event, TornLine, read_applied, read_events
from rafting.settings import Settings

log = logging.getLogger(__name__)


class Run(RunDir):
    """A run directory and its records, each read when first needed."""

    @classmethod
    def load(cls, path: Path | None) -> "Run":
        """The run at `path` (default runs/latest); RunDirError if there is none."""
        return cls.open(path)

    @classmethod
    def of(cls, run: RunDir) -> "Run":
        """`run` itself if it is loaded already, else its directory loaded."""
        if isinstance(run, Run):
            return run
        return cls(run.path)

    def settings(self) -> Settings:
        if "_settings" not in self.__dict__:
            self._settings = super().settings()
        return self._settings

    # --- what each process wrote --------------------------------------------------------

    @cached_property
    def supervisor_events(self) -> list[Event]:
        """The supervisor's rows: supervisor-events.csv once merged, else events.csv."""
        kept = self.supervisor_events_file
        return read_events(kept if kept.exists() else self.events_file)

    @cached_property
    def merged_events(self) -> list[Event]:
        """The rows of the run's merged events.csv, as last written (none
        before the first merge: events.csv is then the supervisor's own)."""
        if not self.supervisor_events_file.exists():
            return []
        return read_events(self.events_file)

    @cached_property
    def node_events(self) -> dict[int, list[Event]]:
        """node -> the rows of its events.csv, in file order."""
        self._events_torn: dict[int, list[TornLine]] = {n: [] for n in self.node_ids()}
        return {n: read_events(self.node_dir(n) / "events.csv", n, self._events_torn[n]) for n in self.node_ids()}

    @cached_property
    def views(self) -> dict[int, NodeView]:
        """node -> its own positions.csv."""
        return {n: NodeView.read(self.node_dir(n) / "positions.csv") for n in self.node_ids()}

    @cached_property
    def applied(self) -> dict[int, list[AppliedRow]]:
        """node -> the rows of its applied.csv, for the nodes that have one."""
        files = {n: self.node_dir(n) / "applied.csv" for n in self.node_ids()}
        self._applied_torn: dict[int, list[TornLine]] = {n: [] for n in files}
        return {n: read_applied(path, self._applied_torn[n]) for n, path in files.items() if path.is_file()}

    @cached_property
    def model_state(self) -> tuple[tuple[str, ...], dict]:
        """The dynamics model's extra columns and values, read once (cluster/record/model_state.py)."""
        return model_state.read(self)

    @cached_property
    def torn(self) -> dict[int, list[TornLine]]:
        """node -> the lines of its applied.csv, positions.csv and events.csv
        that are no whole rows (a write cut short: a crash, a full disk),
        which were read as no row at all (rafting/records)."""
        self.applied, self.node_events  # noqa: B018 - read (once), keeping their torn lines aside
        out = {}
        for n in self.node_ids():
            lines = self._applied_torn.get(n, []) + self.views[n].torn + self._events_torn.get(n, [])
            if lines:
                out[n] = lines
        return out

    @cached_property
    def positions(self) -> NodeView | None:
        """The run's own positions.csv (None until the run is finished)."""
        return NodeView.read(self.positions_file) if self.positions_file.is_file() else None

    # --- merged --------------------------------------------------------------------------

    @cached_property
    def events(self) -> list[Event]:
        """The run's timeline (cluster/record/events.py): every writer's rows, time-ordered, repeats removed."""
        return timeline.merged(self.supervisor_events, self.node_events)

    @cached_property
    def trajectory(self) -> merging.Trajectory:
        """The nodes' views merged frame by frame (cluster/record/trajectory.py), disagreements kept."""
        return merging.merged(self.views)

    @property
    def committed(self) -> merging.Trajectory:
        """The run's positions.csv if it has one, else the nodes' views merged."""
        if self.positions is not None:
            return merging.Trajectory(self.positions.frames, {}, [])
        return self.trajectory

    def wrote_positions(self, traj: merging.Trajectory) -> None:
        """positions.csv now holds `traj` (written by this process)."""
        self.positions = NodeView(traj.frames, sequence=sorted(traj.frames))
