"""The control laws, over the agents in the formation (rows in rank order).

Goal tracking:   u_i = k (g_i - x_i)
Consensus (the paper's Method section):
                 u_i = -k Σ_{j != i} L_ij e_ij,   e_ij = (x_j - x_i) - (x*_j - x*_i)
With L_ij = -A_ij off the diagonal this is u_i = k Σ_j A_ij e_ij: each agent
moves to shrink its offset error to every neighbour; in stack form
u = -k L (x - x*), which keeps the centroid fixed (1ᵀL = 0) and converges
to x* translated onto the initial centroid.

Float operations are done in a fixed order (the sum runs over j = 0, 1, ...
for every i) so that reference.py, written independently, gives the same
bits; see the note in consensus().
"""

from __future__ import annotations

import numpy as np


def goal_tracking(x: np.ndarray, goals: np.ndarray, k: float) -> np.ndarray:
    """u = k (g - x), row by row."""
    return k * (goals - x)


def consensus(x: np.ndarray, x_star: np.ndarray, lap: np.ndarray, k: float) -> np.ndarray:
    """u_i = -k Σ_{j != i} L_ij e_ij for all i at once."""
    n = x.shape[0]
    s = np.zeros_like(x)
    for j in range(n):
        # Vectorised over i, sequential over j: np.sum would use pairwise
        # summation and change the rounding. The j == i term is L_ii·(0 - 0)
        # = +0.0, and adding +0.0 leaves s unchanged bit for bit (s is never
        # -0.0: it starts at +0.0 and round-to-nearest sums to +0.0), so the
        # paper's "j != i" needs no mask.
        e = (x[j] - x) - (x_star[j] - x_star)
        s = s + lap[:, j, None] * e
    return (-k) * s
