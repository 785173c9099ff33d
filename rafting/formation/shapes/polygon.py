"""The regular polygon of `radius` about `center` (rafting/formation/polygon.py)."""

from __future__ import annotations

from typing import Any

import numpy as np

from rafting.formation.polygon import vertices


def goals(n: int, s: Any) -> np.ndarray:
    return vertices(n, s.radius, s.center)
