"""Unicycle: position and heading θ, inputs v (forward speed) and ω (turn rate):

    x ← x + v·cos θ·dt,   y ← y + v·sin θ·dt,   θ ← θ + ω·dt

driven by the standard go-to-goal mapping of a desired planar velocity
u = (ux, uy) (the law's output, as Robotarium's single-integrator-to-unicycle
map): v is u's component along the heading, capped at ±v_max, and ω turns
the heading towards u, ω = k·α with α = atan2(u's lateral, u's forward
component), capped at ±omega_max. Unsaturated, the position error shrinks
by (I - k·dt·h hᵀ) and the heading error by 1 - k·dt per frame: the same
bound k·λ·dt < 2 as the single integrator. An agent that gets no input
(u = 0: v = ω = 0) stands still, as a single integrator does.

The headings start drawn per agent from the seed (rafting/formation/commands.py
draws them), so that a figure shows them turn.
"""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np

COLUMNS: tuple[str, ...] = ("theta",)


def initial(s: Any, agents: list[int]) -> np.ndarray:
    out = np.empty((len(agents), 1), dtype=np.float64)
    for i, a in enumerate(agents):
        # A generator of its own, beside the position's (commands.py draw_position):
        # the positions stay those of the other models.
        out[i, 0] = random.Random(f"{s.seed}/{a}/heading").uniform(-math.pi, math.pi)
    return out


def rest(n: int) -> np.ndarray:
    return np.zeros((n, 1), dtype=np.float64)


def _clip(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value


def _go_to_goal(ux: float, uy: float, theta: float, s: Any) -> tuple[float, float]:
    c, sn = math.cos(theta), math.sin(theta)
    forward = c * ux + sn * uy
    lateral = c * uy - sn * ux
    if forward == 0.0 and lateral == 0.0:
        return 0.0, 0.0
    return _clip(forward, s.v_max), _clip(s.k * math.atan2(lateral, forward), s.omega_max)


def actuate(u: np.ndarray, x: np.ndarray, extra: np.ndarray, s: Any) -> np.ndarray:
    """(v, ω) per agent, row by row."""
    out = np.empty_like(u)
    for i, ((ux, uy), (theta,)) in enumerate(zip(u.tolist(), extra.tolist())):
        out[i] = _go_to_goal(ux, uy, theta, s)
    return out


def step(x: np.ndarray, extra: np.ndarray, inputs: np.ndarray, s: Any) -> tuple[np.ndarray, np.ndarray]:
    theta = extra[:, 0]
    heading = np.empty_like(x)
    for i, t in enumerate(theta.tolist()):
        heading[i] = (math.cos(t), math.sin(t))  # scalar libm: the reference's bits
    v, w = inputs[:, 0:1], inputs[:, 1:2]
    return x + (v * heading) * s.dt, extra + w * s.dt


def reference_step(x: list[float], extra: list[float], u: list[float], s: Any) -> tuple[list[float], list[float]]:
    theta = extra[0]
    v, w = _go_to_goal(u[0], u[1], theta, s)
    return ([x[0] + (v * math.cos(theta)) * s.dt, x[1] + (v * math.sin(theta)) * s.dt],
            [theta + w * s.dt])


def stable(s: Any, lam: float) -> str:
    for name in ("v_max", "omega_max"):
        value = getattr(s, name)
        if not value > 0.0:
            return f"the unicycle needs {name} > 0, got {value!r}"
    kdt = s.k * s.dt * lam
    if kdt < 2.0:
        return ""
    return (f"unstable: the unicycle needs k·λ·dt < 2, but k={s.k}, dt={s.dt} and λ={lam:g} give "
            f"{kdt:g}; use k < {2.0 / (s.dt * lam):g}")
