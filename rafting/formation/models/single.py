"""Single integrator ẋ = u, by forward Euler: x ← x + u·dt (the paper's agents).

Goal tracking scales the error by 1 - k·dt each frame, the consensus law by
I - k·dt·L: stable iff k·λ·dt < 2.
"""

from __future__ import annotations

from typing import Any

import numpy as np

COLUMNS: tuple[str, ...] = ()


def initial(s: Any, agents: list[int]) -> np.ndarray:
    return np.zeros((len(agents), 0), dtype=np.float64)


def rest(n: int) -> np.ndarray:
    return np.zeros((n, 0), dtype=np.float64)


def actuate(u: np.ndarray, x: np.ndarray, extra: np.ndarray, s: Any) -> np.ndarray:
    return u


def step(x: np.ndarray, extra: np.ndarray, inputs: np.ndarray, s: Any) -> tuple[np.ndarray, np.ndarray]:
    # Multiply, then add: the two roundings the reference makes.
    return x + inputs * s.dt, extra


def reference_step(x: list[float], extra: list[float], u: list[float], s: Any) -> tuple[list[float], list[float]]:
    return [x[0] + u[0] * s.dt, x[1] + u[1] * s.dt], extra


def stable(s: Any, lam: float) -> str:
    kdt = s.k * s.dt * lam
    if kdt < 2.0:
        return ""
    if lam == 1.0:
        return (f"unstable: goal tracking needs 0 < k·dt < 2, but k={s.k} and dt={s.dt} "
                f"give k·dt={s.k * s.dt:g}; use k < {2.0 / s.dt:g}")
    return (f"unstable: the single integrator needs k·dt·λ < 2, but k={s.k}, dt={s.dt} and λ={lam:g} "
            f"give {kdt:g}; use k < {2.0 / (s.dt * lam):g}")
