"""Goal positions: the vertices of a regular n-gon, one per agent in the formation.

The agent of rank r (its place among the formation's agents sorted by id)
gets vertex r at angle 2πr/n + π/n, radius R, about the centre. The π/n
offset puts the polygon's flat side at the bottom (triangle (0.5, 0.866),
(-1, 0), (0.5, -0.866); square from (0.7071, 0.7071) anticlockwise). Ranks,
not ids, so that when agents leave or join (Scenarios C and G) the survivors
re-spread over a regular polygon of the new order instead of leaving holes.

Every node asks for the same polygon every frame (its goals and its
positions.csv rows), and 2n libm calls from Python were the largest cost of a
learner's frame: the polygon is computed once per (n, radius, centre) and
handed out read-only.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np


def vertices(n: int, radius: float = 1.0, center: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """n×2 float64, read-only (shared by every caller): vertex r of the
    regular n-gon in row r.  Copy it to change it."""
    return _vertices(n, float(radius), float(center[0]), float(center[1]))


@functools.lru_cache(maxsize=32)  # a few orders at a time: joins and leaves change n
def _vertices(n: int, radius: float, cx: float, cy: float) -> np.ndarray:
    out = np.empty((n, 2), dtype=np.float64)
    for r in range(n):
        # Scalar libm calls, one expression: every node and the reference get
        # the same bits for the same n.
        angle = 2.0 * math.pi * r / n + math.pi / n
        out[r, 0] = cx + radius * math.cos(angle)
        out[r, 1] = cy + radius * math.sin(angle)
    out.setflags(write=False)
    return out
