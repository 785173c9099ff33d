"""The final-formation verdict of a run whose shape is not (only) the
regular polygon: `check`'s "final formation" (cluster/record/check.py keeps
its own "final polygon" verdict, with the polygon's radius and sides, for a
run that is a polygon from start to end).

The shape that ran is the run's settings with every `reshape` the
supervisor recorded laid over them in order (its detail holds the action's
key=value words, cluster/actions.py). A converged run must end with every
agent within tolerance of its goal (the error column) and with goals that
are the shape's for the formation's size: exactly (to 1e-9) under the goal
law or a user's, and up to a translation under the consensus law, whose
shape sits on the formation's centroid.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from cluster.record.trajectory import TOLERANCE, NodeView, in_formation, max_error
from rafting.formation import FormationSettings, shapes
from rafting.records import Event

_WORD = re.compile(r"\b(shape|spacing|heading|points)=(\S+)")


def shape_that_ran(settings: FormationSettings, events: list[Event]) -> FormationSettings:
    """`settings` with the reshapes of `events` applied in order."""
    for e in events:
        if e.type != "reshape":
            continue
        changes: dict = {}
        for key, value in _WORD.findall(e.detail.split(":")[0]):
            try:
                if key == "shape":
                    changes[key] = value
                elif key == "points":
                    changes[key] = tuple(tuple(float(c) for c in p.split(",")) for p in value.split(";"))
                else:
                    changes[key] = float(value)
            except ValueError:
                continue
        if changes:
            settings = dataclasses.replace(settings, **changes)
    return settings


def reshaped(events: list[Event]) -> bool:
    return any(e.type == "reshape" for e in events)


class FinalFrame:
    """The last frame of a converged run, as a final-shape verdict reads it."""

    def __init__(self, view: NodeView, last: int, tol: float) -> None:
        self.last, self.tol = last, tol
        self.rows = {a: row.numbers for a, row in sorted(view.frames[last].items())}
        self.members = [a for a, v in self.rows.items() if in_formation(v)]
        self.worst = max_error(view.frames[last])


def final_frame(out, name: str, s: FormationSettings, view: NodeView, expected_order: int | None,
                order_text) -> FinalFrame | None:
    """The run's last frame, or None once `out` says why there is no verdict
    `name` to give: no frames, the wrong number of agents (failed), or not
    converged (skipped).  `order_text(n)` says how many agents there are."""
    if not view.frames:
        out.skipped(name, f"{name}: no frames")
        return None
    frame = FinalFrame(view, max(view.frames), TOLERANCE * s.radius)
    n, last = len(frame.members), frame.last
    if expected_order is not None and n != expected_order:
        out.failed(name, f"{name} at frame {last}: {n} agents in the formation, expected {expected_order}")
        return None
    if frame.worst is None or not frame.worst < frame.tol:
        worst = frame.worst
        out.skipped(name, f"{name} at frame {last} ({order_text(n)}): not converged "
                          f"(max error {'none' if worst is None else f'{worst:.3g}'} >= tolerance {frame.tol:g})")
        return None
    return frame


def final_shape(out, s: FormationSettings, view: NodeView, expected_order: int | None) -> None:
    """The "final formation" verdict into `out` (check.py's Verdicts) for the shape `s` that ran."""
    name = "final formation"

    def order_text(n: int) -> str:
        return f"{s.shape}, {n} agents" + (f", expected {expected_order}" if expected_order is not None else "")

    frame = final_frame(out, name, s, view, expected_order, order_text)
    if frame is None:
        return
    rows, members, last, tol = frame.rows, frame.members, frame.last, frame.tol
    n = len(members)
    order_text_n = order_text(n).split(", ", 1)[1]
    goals = np.array([rows[a][2:4] for a in members])
    x = np.array([rows[a][:2] for a in members])
    try:
        star = np.array(shapes.goals(s, n))
    except ValueError as exc:
        out.failed(name, f"final formation at frame {last}: {exc}")
        return
    if s.law == "consensus":  # the shape on the formation's centroid
        star = star - star.mean(axis=0) + goals.mean(axis=0)
    off = float(np.max(np.abs(goals - star))) if n else 0.0
    reach = float(np.max(np.linalg.norm(x - star, axis=1))) if n else 0.0
    what = f"final formation at frame {last} a {s.shape} of {order_text_n}"
    if off > 1e-9:
        out.failed(name, f"{what}: the goals are {off:.3g} off the {s.shape}'s points")
    elif not reach < tol:
        out.failed(name, f"{what}: an agent is {reach:.3g} from its point of the {s.shape}")
    else:
        out.passed(name, f"{what} ({_describe(s, n)}; every agent within {reach:.2g} of its point, "
                         f"tolerance {tol:g})")


def _describe(s: FormationSettings, n: int) -> str:
    if s.shape == "grid":
        cols, rows = shapes.grid.shape_of(n)
        return f"{cols} × {rows} grid, spacing {s.spacing:g}"
    if s.shape in ("line", "wedge"):
        return f"spacing {s.spacing:g}, heading {s.heading:g}°"
    if s.shape == "points":
        return f"{n} of {len(s.points)} given points"
    return f"radius {s.radius:g}"
