"""Double integrator: position and velocity, the input an acceleration, with
linear damping c (`damping`), by semi-implicit Euler:

    v ← v + (u - c·v)·dt,    x ← x + v·dt   (the new v)

Under u = -k·λ·e (goal tracking: λ = 1) the error and the velocity evolve by
[[1 - kλdt², dt(1 - c·dt)], [-kλdt, 1 - c·dt]], whose trace is
2 - c·dt - kλdt² and determinant 1 - c·dt. Jury's test: it is stable iff
0 < c·dt < 2 and 0 < kλdt² < 4 - 2c·dt. Undamped (c = 0) it oscillates for
ever, which `stable` refuses too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

COLUMNS: tuple[str, ...] = ("vx", "vy")


def initial(s: Any, agents: list[int]) -> np.ndarray:
    return np.zeros((len(agents), 2), dtype=np.float64)  # at rest


def rest(n: int) -> np.ndarray:
    return np.zeros((n, 2), dtype=np.float64)


def actuate(u: np.ndarray, x: np.ndarray, extra: np.ndarray, s: Any) -> np.ndarray:
    return u


def step(x: np.ndarray, extra: np.ndarray, inputs: np.ndarray, s: Any) -> tuple[np.ndarray, np.ndarray]:
    v = extra + (inputs - s.damping * extra) * s.dt
    return x + v * s.dt, v


def reference_step(x: list[float], extra: list[float], u: list[float], s: Any) -> tuple[list[float], list[float]]:
    vx = extra[0] + (u[0] - s.damping * extra[0]) * s.dt
    vy = extra[1] + (u[1] - s.damping * extra[1]) * s.dt
    return [x[0] + vx * s.dt, x[1] + vy * s.dt], [vx, vy]


def stable(s: Any, lam: float) -> str:
    cdt = s.damping * s.dt
    if not 0.0 < cdt < 2.0:
        return (f"unstable: the double integrator needs 0 < damping·dt < 2, but damping={s.damping} and "
                f"dt={s.dt} give {cdt:g}; use damping={2.0 * s.k ** 0.5:g} (critical for k={s.k})"
                if cdt <= 0.0 else
                f"unstable: the double integrator needs 0 < damping·dt < 2, but damping={s.damping} and "
                f"dt={s.dt} give {cdt:g}; use damping < {2.0 / s.dt:g}")
    bound = (4.0 - 2.0 * cdt) / (lam * s.dt * s.dt)
    if lam == 0.0 or s.k < bound:
        return ""
    return (f"unstable: the double integrator needs k·λ·dt² < 4 - 2·damping·dt, but k={s.k}, λ={lam:g}, "
            f"dt={s.dt} and damping={s.damping} give {s.k * lam * s.dt * s.dt:g} >= {4.0 - 2.0 * cdt:g}; "
            f"use k < {bound:g}")
