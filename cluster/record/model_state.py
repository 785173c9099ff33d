"""The dynamics model's extra state of a run (vx, vy or theta), read from
the nodes' positions.csv files, where it follows the usual columns
(rafting/formation/models).

Every node that wrote an agent's row at a frame wrote the same bits (check
compares the digests, which cover this state), so the first node to have a
row gives it. The run's positions.csv carries these columns after its own,
and the figures draw the unicycles' headings from them.
"""

from __future__ import annotations

from cluster.rundir import RunDir
from rafting.formation.models import model
from rafting.records import POSITION_FIELDS, read_rows

State = dict[tuple[int, int], tuple[str, ...]]


def columns(run: RunDir) -> tuple[str, ...]:
    """The extra columns of the run's model ((), ("vx", "vy") or ("theta",))."""
    try:
        return tuple(model(run.settings().formation.dynamics).COLUMNS)
    except Exception:  # no readable settings: no extra state to tell
        return ()


def read(run: RunDir) -> tuple[tuple[str, ...], State]:
    """(columns, {(frame, agent): values as written}) over every node's file."""
    cols = columns(run)
    state: State = {}
    if not cols:
        return cols, state
    for node in run.node_ids():
        path = run.node_dir(node) / "positions.csv"
        if not path.is_file():
            continue
        for r in read_rows(path):
            if any(c not in r for c in cols):
                break  # written by another model (or before it had columns): nothing to take
            try:
                key = (int(r["frame"]), int(r["agent"]))
            except (KeyError, ValueError):
                continue
            state.setdefault(key, tuple(r[c] for c in cols))
    return cols, state


def with_state(rows, cols: tuple[str, ...], state: State):
    """Position rows (POSITION_FIELDS) followed by the extra columns (blank where unknown)."""
    blank = ("",) * len(cols)
    for row in rows:
        yield (*row, *state.get((int(row[0]), int(row[1])), blank))


__all__ = ["POSITION_FIELDS", "columns", "read", "with_state"]
