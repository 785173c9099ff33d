"""A shape given point by point: rank r goes to points[r] (the points are
absolute; `center` does not move them). More agents than points is an error
(`shapes.check`, refused by `FormationSettings.validate`)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np


def goals(n: int, s: Any) -> np.ndarray:
    if n > len(s.points):
        raise ValueError(f"shape 'points' gives {len(s.points)} point(s) for {n} agents")
    return _points(tuple(tuple(map(float, p)) for p in s.points[:n]))


@functools.lru_cache(maxsize=32)
def _points(pts: tuple[tuple[float, float], ...]) -> np.ndarray:
    out = np.array(pts, dtype=np.float64).reshape(len(pts), 2)
    out.setflags(write=False)
    return out
