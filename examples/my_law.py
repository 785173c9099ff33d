"""An example of your own control law (docs/extending.md).

Run it with `PYTHONPATH=examples rafting-cluster up --agents 3 --law my_law:saturated`.
Every node calls it with keyword arguments only; take what you need and
leave the rest to **_.
"""

import numpy as np


def saturated(x, goals, k, **_):
    """Goal tracking whose speed is capped at 1: u = k(g - x), scaled down to length <= 1."""
    u = k * (goals - x)
    speed = np.linalg.norm(u, axis=1, keepdims=True)
    return u / np.maximum(speed, 1.0)


def damped_pd(x, goals, k, v=None, **_):
    """For the double integrator: a spring to the goal plus extra damping of the velocity."""
    u = k * (goals - x)
    return u if v is None else u - 0.5 * v
