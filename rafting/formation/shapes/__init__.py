"""Formation shapes: each a function from (number of agents, settings) to goals.

A shape gives the agent of rank r (its place among the formation's agents
sorted by id) row r of an n×2 float64 array. Ranks, not ids, so a join or a
leave re-forms the same shape for the new count. Every shape computes its
points with scalar libm calls in one fixed order, so every node and the
reference get the same bits, and caches them per (n, settings) read-only:
every node asks for its goals every frame.

    polygon   the regular n-gon of `radius` about `center` (the default)
    line      n points `spacing` apart along `heading`, centred on `center`
    grid      ⌈√n⌉ columns `spacing` apart, rows below, centred on `center`
    wedge     a V: rank 0 at `center`, the others alternately left and right
              behind it, `spacing` apart along arms 45° off the back axis
    points    the given `points`, one per agent (an error if too few)
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from rafting.formation.shapes import grid, line, points, polygon, wedge

SHAPES: dict[str, Callable[[int, Any], np.ndarray]] = {
    "polygon": polygon.goals,
    "line": line.goals,
    "grid": grid.goals,
    "wedge": wedge.goals,
    "points": points.goals,
}


def goals(settings: Any, n: int) -> np.ndarray:
    """n×2 goals of `settings.shape` for n agents, read-only (copy to change)."""
    shape = SHAPES.get(settings.shape)
    if shape is None:
        raise ValueError(f"shape must be one of {', '.join(SHAPES)}, got {settings.shape!r}")
    return shape(n, settings)


def check(settings: Any, n: int) -> str:
    """Why `settings`' shape cannot hold n agents ("" if it can)."""
    if settings.shape == "points" and n > len(settings.points):
        return (f"shape 'points' gives {len(settings.points)} point(s) but the formation has {n} agents; "
                f"give at least {n} points")
    return ""


__all__ = ["SHAPES", "check", "goals"]
