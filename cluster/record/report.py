"""A run's report: one timeline of events, one committed trajectory, one summary.

What a finished run leaves (`finish`) is made in three rooms, from one
reading of its files (cluster/record/run.py), and written here: the rooms merge
rows and know no file.

    events.csv     cluster/record/events.py      the nodes' and the supervisor's rows merged, and the table
    positions.csv  cluster/record/trajectory.py  the nodes' views merged, disagreements kept
    summary.json   cluster/record/summary.py     convergence, elections, failovers, latency

The functions below take a RunDir or a Run: given a RunDir they read it
(once per call), given a Run they use what it has read already.
"""

from __future__ import annotations

import logging
import os

from cluster.record import model_state
from cluster.record import events as _events
from cluster.record.events import FAULT_TYPES, RAFT_TYPES, ROUTINE_TYPES, leaders_by_term, shown
from cluster.record.run import Run
from cluster.rundir import SUPERVISOR_EVENTS, RunDir
from cluster.record.summary import commit_latency, failovers, finite, framing, summary
from cluster.record.trajectory import TOLERANCE, NodeView, Trajectory, convergence_frame, final_state, max_error
from rafting.records import EVENT_FIELDS, POSITION_FIELDS, Event, read_events, write_table

log = logging.getLogger(__name__)


def finish(run: RunDir) -> dict:
    """Everything a finished run leaves: merged events.csv, positions.csv, summary.json."""
    run = Run.of(run)
    merge_events(run)
    _write_positions(run)
    return summary(run)


def merge_events(run: RunDir) -> list[Event]:
    """Write the run's merged timeline (cluster/record/events.py) to its events.csv,
    replacing the supervisor-only file, which is first moved to
    supervisor-events.csv, so merging again gives the same file."""
    run = Run.of(run)
    kept = run.supervisor_events_file
    if not kept.exists():
        if run.events_file.exists():
            os.replace(run.events_file, kept)
        else:
            write_table(kept, EVENT_FIELDS, [])
    events = run.events
    origin = events[0].wall_time if events else 0.0
    write_table(run.events_file, EVENT_FIELDS, (e.row(origin) for e in events))
    run.merged_events = events  # what the file now holds (check reads its leader rows)
    log.info("merged %d events into %s", len(events), run.events_file)
    return events


def _write_positions(run: Run) -> Trajectory:
    """The nodes' views merged (cluster/record/trajectory.py), written to the run's positions.csv."""
    traj = run.trajectory
    cols, state = run.model_state  # the model's vx, vy or theta after the usual columns
    write_table(run.positions_file, POSITION_FIELDS + cols, model_state.with_state(traj.rows(), cols, state))
    run.wrote_positions(traj)
    log.info("wrote %d frames to %s", len(traj.frames), run.positions_file)
    return traj


def collect_events(run: RunDir) -> list[Event]:
    """The merged timeline, in memory (nothing is written)."""
    return Run.of(run).events


def events_table(run: RunDir, latex: bool = False, everything: bool = False, raft: bool = False) -> str:
    """The timeline printed like the paper's Table III (cluster/record/events.py)."""
    return _events.events_table(Run.of(run).events, latex=latex, everything=everything, raft=raft)


def committed_trajectory(run: RunDir, write: bool = True) -> Trajectory:
    """The nodes' views merged; written to the run's positions.csv unless write is False."""
    run = Run.of(run)
    return _write_positions(run) if write else run.trajectory


def load_trajectory(run: RunDir) -> Trajectory:
    """The run's positions.csv if it has one, else the nodes' views merged in memory."""
    return Run.of(run).committed


__all__ = [
    "EVENT_FIELDS", "FAULT_TYPES", "RAFT_TYPES", "ROUTINE_TYPES", "SUPERVISOR_EVENTS", "TOLERANCE",
    "Event", "NodeView", "Run", "Trajectory", "collect_events", "commit_latency", "committed_trajectory",
    "convergence_frame", "events_table", "failovers", "final_state", "finish", "finite", "framing",
    "leaders_by_term", "load_trajectory", "max_error", "merge_events", "read_events", "shown", "summary",
]
