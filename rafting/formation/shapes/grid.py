"""A grid: ⌈√n⌉ columns `spacing` apart, filled row by row from the top left,
the whole block (its last row perhaps short) centred on `center`.
Nine agents make a 3 × 3 grid, ten a 4-column grid of three rows.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np


def shape_of(n: int) -> tuple[int, int]:
    """(columns, rows) of the grid of n agents."""
    cols = max(1, math.isqrt(n - 1) + 1) if n > 0 else 1
    return cols, -(-n // cols) if n else 0


def goals(n: int, s: Any) -> np.ndarray:
    return _grid(n, float(s.spacing), float(s.center[0]), float(s.center[1]))


@functools.lru_cache(maxsize=32)
def _grid(n: int, spacing: float, cx: float, cy: float) -> np.ndarray:
    cols, rows = shape_of(n)
    out = np.empty((n, 2), dtype=np.float64)
    for r in range(n):
        out[r, 0] = cx + (r % cols - (cols - 1) / 2.0) * spacing
        out[r, 1] = cy + ((rows - 1) / 2.0 - r // cols) * spacing
    out.setflags(write=False)
    return out
