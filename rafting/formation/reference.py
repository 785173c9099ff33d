"""A plain numpy simulation of the laws, written from the paper, not through Swarm.

The yardstick of the design's target "fault-free frames equal a plain
in-process numpy simulation of the same law exactly". It shares only the
shapes' goals (the goals are an input, not the law) and each dynamics
model's scalar `reference_step` (models/, written out apart from the
vectorised step the swarm runs), and builds its own Laplacian. Its float
operations are those of the law as written — u first, then the model's
step; the consensus sum over j != i in ascending j — so a run through
replicated commands that agrees with it agrees bit for bit, and any drift
(a skipped or doubled frame, a stale input) shows as inequality. A user's
law is called as the swarm calls it, on the formation's rows.

Segments chain: to re-integrate a schedule with formation changes or joins,
integrate up to the change, edit the last row (or the mask), integrate on.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from rafting.formation import shapes
from rafting.formation.commands import initial_extra
from rafting.formation.models import model
from rafting.formation.settings import FormationSettings
from rafting.formation.user_law import is_user_law, load


def integrate(
    settings: FormationSettings,
    initial_positions: np.ndarray,
    frames: int,
    in_formation: Sequence[bool] | None = None,
    extra: np.ndarray | None = None,
) -> np.ndarray:
    """Trajectory of shape (frames + 1)×n×2: row f is the state at frame f (row 0 the start).

    Rows of initial_positions are the agents in ascending id order; agents
    with in_formation False get no input and take no part in the shape.
    `extra` is the model's starting extra state (default: that of agents 0..n-1).
    """
    return integrate_state(settings, initial_positions, frames, in_formation, extra)[0]


def integrate_state(
    settings: FormationSettings,
    initial_positions: np.ndarray,
    frames: int,
    in_formation: Sequence[bool] | None = None,
    extra: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(positions, extra) trajectories: (frames + 1)×n×2 and (frames + 1)×n×c."""
    x = np.array(initial_positions, dtype=np.float64).reshape(-1, 2)
    n = len(x)
    dyn = model(settings.dynamics)
    c = len(dyn.COLUMNS)
    z = initial_extra(settings, range(n)) if extra is None else np.array(extra, dtype=np.float64).reshape(n, c)
    mask = [True] * n if in_formation is None else [bool(b) for b in in_formation]
    members = [i for i in range(n) if mask[i]]
    m = len(members)
    k = settings.k
    star = shapes.goals(settings, m)
    lap = _laplacian(settings.graph, m)
    user = load(settings.law) if is_user_law(settings.law) else None

    out = np.empty((frames + 1, n, 2), dtype=np.float64)
    out_extra = np.empty((frames + 1, n, c), dtype=np.float64)
    out[0], out_extra[0] = x, z
    for f in range(1, frames + 1):
        u = np.zeros((n, 2), dtype=np.float64)
        if user is not None and m:
            kwargs = {"x": x[members].copy(), "goals": np.array(star), "k": k, "dt": settings.dt,
                      "laplacian": np.array(lap, dtype=np.float64)}
            if settings.dynamics == "double":
                kwargs["v"] = z[members].copy()
            elif settings.dynamics == "unicycle":
                kwargs["theta"] = z[members, 0].copy()
            u[members] = user(f, **kwargs)
        for r, i in enumerate(members):
            if user is not None:
                continue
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
        nx, nz = np.empty_like(x), np.empty_like(z)
        for i in range(n):
            xi, zi = dyn.reference_step(x[i].tolist(), z[i].tolist(), u[i].tolist(), settings)
            nx[i], nz[i] = xi, zi
        x, z = nx, nz
        out[f], out_extra[f] = x, z
    return out, out_extra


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
