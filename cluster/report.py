"""A run's report: one timeline of events, one committed trajectory, one summary.

What a finished run leaves (`finish`) is made in three rooms, from one
reading of its files (cluster/run.py):

    events.csv     cluster/events.py      the nodes' and the supervisor's rows merged, and the table
    positions.csv  cluster/trajectory.py  the nodes' views merged, disagreements kept
    summary.json   cluster/summary.py     convergence, elections, failovers, latency

The functions below take a RunDir or a Run: given a RunDir they read it
(once per call), given a Run they use what it has read already.
"""

from __future__ import annotations

from cluster import events as _events
from cluster import trajectory as _trajectory
from cluster.events import FAULT_TYPES, ROUTINE_TYPES, leaders_by_term
from cluster.run import NodeView, Run
from cluster.rundir import SUPERVISOR_EVENTS, RunDir
from cluster.summary import commit_latency, failovers, finite, frame_rate, summary
from cluster.trajectory import TOLERANCE, Trajectory, convergence_frame, final_state, max_error
from rafting.records import EVENT_FIELDS, Event, read_events


def finish(run: RunDir) -> dict:
    """Everything a finished run leaves: merged events.csv, positions.csv, summary.json."""
    run = Run.of(run)
    _events.merge_events(run)
    _trajectory.write_positions(run)
    return summary(run)


def merge_events(run: RunDir) -> list[Event]:
    """The merged timeline, written to the run's events.csv (cluster/events.py)."""
    return _events.merge_events(Run.of(run))


def collect_events(run: RunDir) -> list[Event]:
    """The merged timeline, in memory (nothing is written)."""
    return Run.of(run).events


def events_table(run: RunDir, latex: bool = False, everything: bool = False) -> str:
    """The timeline printed like the paper's Table III (cluster/events.py)."""
    return _events.events_table(Run.of(run), latex=latex, everything=everything)


def committed_trajectory(run: RunDir, write: bool = True) -> Trajectory:
    """The nodes' views merged; written to the run's positions.csv unless write is False."""
    run = Run.of(run)
    return _trajectory.write_positions(run) if write else run.trajectory


def load_trajectory(run: RunDir) -> Trajectory:
    """The run's positions.csv if it has one, else the nodes' views merged in memory."""
    return Run.of(run).committed


__all__ = [
    "EVENT_FIELDS", "FAULT_TYPES", "ROUTINE_TYPES", "SUPERVISOR_EVENTS", "TOLERANCE",
    "Event", "NodeView", "Run", "Trajectory", "collect_events", "commit_latency", "committed_trajectory",
    "convergence_frame", "events_table", "failovers", "final_state", "finish", "finite", "frame_rate",
    "leaders_by_term", "load_trajectory", "max_error", "merge_events", "read_events", "summary",
]
