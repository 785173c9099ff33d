"""The formation graph G = (V, E) and its Laplacian L = D - A (paper, Method).

The consensus law u = -k L (x - x*) discretised with a forward-Euler step of
dt multiplies the formation error by I - k·dt·L each frame. L is symmetric
positive semi-definite, so the error decays iff every non-zero eigenvalue λ
satisfies |1 - k·dt·λ| < 1, i.e. k·dt < 2/λmax(L). The eigenvalues of the two
graphs we offer have closed forms, so no eigen-solver is needed (and the
bound is the same bit for bit on every node):

- complete graph K_n (the paper's sum over every j != i): λmax = n;
- ring C_n (agent of rank r linked to ranks r±1): λ_m = 2 - 2 cos(2πm/n),
  largest at m = ⌊n/2⌋ (4 for even n, 2 + 2 cos(π/n) for odd n).
"""

from __future__ import annotations

import math

import numpy as np

GRAPHS = ("complete", "ring")


def adjacency(graph: str, n: int) -> np.ndarray:
    """A over n agents in rank order (float64, symmetric, zero diagonal)."""
    if graph not in GRAPHS:
        raise ValueError(f"unknown formation graph {graph!r}; choose one of {', '.join(GRAPHS)}")
    a = np.zeros((n, n), dtype=np.float64)
    if n < 2:
        return a
    if graph == "complete":
        a[:] = 1.0
        np.fill_diagonal(a, 0.0)
    else:
        # For n == 2 the "ring" r±1 names the same neighbour twice: one edge.
        for r in range(n):
            a[r, (r + 1) % n] = 1.0
            a[(r + 1) % n, r] = 1.0
    return a


def laplacian(graph: str, n: int) -> np.ndarray:
    """L = D - A over n agents in rank order."""
    a = adjacency(graph, n)
    return np.diag(a.sum(axis=1)) - a


def lambda_max(graph: str, n: int) -> float:
    """Largest eigenvalue of L, from its closed form."""
    if graph not in GRAPHS:
        raise ValueError(f"unknown formation graph {graph!r}; choose one of {', '.join(GRAPHS)}")
    if n < 2:
        return 0.0
    if graph == "complete":
        return float(n)
    if n == 2:
        return 2.0
    return 2.0 - 2.0 * math.cos(2.0 * math.pi * (n // 2) / n)


def max_stable_gain(graph: str, n: int, dt: float) -> float:
    """The consensus law is stable for gains k strictly below this (inf if nothing couples)."""
    lam = lambda_max(graph, n)
    return math.inf if lam == 0.0 else 2.0 / (lam * dt)
