"""A line: n points `spacing` apart along `heading` (degrees), centred on `center`.

Rank r sits at (r - (n-1)/2)·spacing along the heading: rank 0 at the back,
so a line heading 0° runs from left to right in rank order.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np


def goals(n: int, s: Any) -> np.ndarray:
    return _line(n, float(s.spacing), float(s.heading), float(s.center[0]), float(s.center[1]))


@functools.lru_cache(maxsize=32)
def _line(n: int, spacing: float, heading: float, cx: float, cy: float) -> np.ndarray:
    h = math.radians(heading)
    c, s = math.cos(h), math.sin(h)
    out = np.empty((n, 2), dtype=np.float64)
    for r in range(n):
        d = (r - (n - 1) / 2.0) * spacing
        out[r, 0] = cx + d * c
        out[r, 1] = cy + d * s
    out.setflags(write=False)
    return out
