"""A wedge (a V, as geese fly): rank 0 at `center`, pointing along `heading`
(degrees); rank r >= 1 is ⌈r/2⌉·spacing behind it on the left arm (odd r)
or the right arm (even r), the arms 45° off the back axis.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np


def goals(n: int, s: Any) -> np.ndarray:
    return _wedge(n, float(s.spacing), float(s.heading), float(s.center[0]), float(s.center[1]))


@functools.lru_cache(maxsize=32)
def _wedge(n: int, spacing: float, heading: float, cx: float, cy: float) -> np.ndarray:
    h = math.radians(heading)
    out = np.empty((n, 2), dtype=np.float64)
    for r in range(n):
        if r == 0:
            out[r] = (cx, cy)
            continue
        side = 1.0 if r % 2 else -1.0  # left of the heading, then right
        arm = h + math.pi - side * math.pi / 4.0
        d = ((r + 1) // 2) * spacing
        out[r, 0] = cx + d * math.cos(arm)
        out[r, 1] = cy + d * math.sin(arm)
    out.setflags(write=False)
    return out
