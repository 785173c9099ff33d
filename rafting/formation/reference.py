"""A plain numpy simulation of the laws, written from the paper, not through Swarm.

The yardstick of the design's target "fault-free frames equal a plain
in-process numpy simulation of the same law exactly". It shares only the
polygon's vertices (the goals are an input, not the law) and builds its own
Laplacian. Its float operations are those of the law as written — u first,
then x + u·dt; the consensus sum over j != i in ascending j — so a run
through replicated commands that agrees with it agrees bit for bit, and
any drift (a skipped or doubled frame, a stale input) shows as inequality.

Segments chain: to re-integrate a schedule with formation changes or joins,
integrate up to the change, edit the last row (or the mask), integrate on.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from rafting.formation.polygon import vertices
from rafting.formation.settings import FormationSettings


def integrate(
    settings: FormationSettings,
    initial_positions: np.ndarray,
    frames: int,
    in_formation: Sequence[bool] | None = None,
) -> np.ndarray:
    """Trajectory of shape (frames + 1)×n×2: row f is the state at frame f (row 0 the start).

    Rows of initial_positions are the agents in ascending id order; agents
    with in_formation False hold still and take no part in the polygon.
    """
    x = np.array(initial_positions, dtype=np.float64).reshape(-1, 2)
    n = len(x)
    mask = [True] * n if in_formation is None else [bool(b) for b in in_formation]
    members = [i for i in range(n) if mask[i]]
    m = len(members)
    k, dt = settings.k, settings.dt
    star = vertices(m, settings.radius, settings.center)
    lap = _laplacian(settings.graph, m)

    out = np.empty((frames + 1, n, 2), dtype=np.float64)
    out[0] = x
    for f in range(1, frames + 1):
        u = np.zeros((n, 2), dtype=np.float64)
        for r, i in enumerate(members):
            if settings.law == "goal":
                u[i] = k * (star[r] - x[i])
            else:
                s = np.zeros(2, dtype=np.float64)
                for q, j in enumerate(members):
                    if q == r:
                        continue
                    e = (x[j] - x[i]) - (star[q] - star[r])
                    s = s + lap[r][q] * e
                u[i] = (-k) * s
        x = x + u * dt
        out[f] = x
    return out


def _laplacian(graph: str, m: int) -> list[list[float]]:
    # Written out from L = D - A for the two graphs, independent of graph.py.
    edges: set[tuple[int, int]] = set()
    if graph == "complete":
        edges = {(a, b) for a in range(m) for b in range(m) if a != b}
    elif graph == "ring":
        for a in range(m if m >= 2 else 0):
            b = (a + 1) % m
            edges |= {(a, b), (b, a)}  # a set: for m == 2 the two "neighbours" are one edge
    else:
        raise ValueError(f"unknown graph {graph!r}")
    lap = [[0.0] * m for _ in range(m)]
    for a, b in edges:
        lap[a][b] = -1.0
        lap[a][a] += 1.0
    return lap
