"""The formation's settings: which law, its gain and step, the shape, the
dynamics, the seed.

The stability bound depends on the dynamics (models/: each model's
`stable`); for the single-integrator agents of the paper:
Single-integrator agents ẋ_i = u_i stepped by forward Euler, x ← x + u·dt.
Goal tracking u = k(g - x) scales the error by (1 - k·dt) each frame, so it
converges iff 0 < k·dt < 2 (monotonically for k·dt <= 1). The consensus law
scales it by I - k·dt·L, which converges iff k·dt < 2/λmax(L) (graph.py);
λmax grows with the formation (n for a complete graph), so a gain that is
fine for three agents can diverge for thirty. `validate` refuses such a
combination and names a gain that would work, instead of letting the swarm
fly apart.

One definition read by the CLI, the scenario loader, the node and snapshots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping


LAWS = ("goal", "consensus")
CONTROLS = ("leader", "agents")


@dataclass(frozen=True)
class FormationSettings:
    law: str = "goal"
    """Control law: "goal" (u_i = k(g_i - x_i)), "consensus" (the paper's u_i = -k Σ_j L_ij e_ij) or your own, "package.module:function" (docs/extending.md)."""
    k: float = 1.0
    """Control gain k (> 0)."""
    dt: float = 0.1
    """Length of one frame in seconds: x ← x + u·dt."""
    radius: float = 1.0
    """Circumradius of the regular polygon the agents form."""
    center: tuple[float, float] = (0.0, 0.0)
    """Centre of the polygon (the goal law's; the consensus law keeps the initial centroid)."""
    control: str = "leader"
    """Who computes the inputs: "leader" (for every agent) or "agents" (each its own)."""
    seed: int = 0
    """Seed of the generator that draws initial (and joining) positions."""
    graph: str = "complete"
    """Formation graph of the consensus law: "complete" (the paper's sum over all j != i) or "ring"."""
    spread: float = 2.0
    """Initial positions are drawn uniformly within ±spread of the centre on each axis."""
    shape: str = "polygon"
    """Formation shape: "polygon" (radius), "line", "grid", "wedge" (spacing, heading) or "points" (points)."""
    spacing: float = 1.0
    """Distance between neighbours in a line, grid or wedge."""
    heading: float = 0.0
    """Direction of a line or wedge, in degrees anticlockwise from the x axis."""
    points: tuple[tuple[float, float], ...] = ()
    """The goals of shape "points", one [x, y] per agent in rank order."""
    dynamics: str = "single"
    """Agent dynamics: "single" (x ← x + u·dt), "double" (u an acceleration, with damping) or "unicycle" (v, ω)."""
    damping: float = 2.0
    """Double integrator: velocity damping c in v ← v + (u - c·v)·dt (2√k is critical)."""
    v_max: float = 1.0
    """Unicycle: largest forward speed |v|."""
    omega_max: float = 2.0
    """Unicycle: largest turn rate |ω|, in radians per second."""

    def __post_init__(self) -> None:
        # TOML and msgpack hand back lists; keep the field hashable and comparable.
        if isinstance(self.center, list):
            object.__setattr__(self, "center", tuple(self.center))
        if isinstance(self.points, list) or any(isinstance(p, list) for p in self.points):
            object.__setattr__(self, "points", tuple(tuple(p) if isinstance(p, list) else p for p in self.points))

    def validate(self, n_agents: int | None = None) -> None:
        """Raise ValueError unless the settings are usable and the law is stable.

        n_agents is the number of agents in the formation; the consensus bound
        depends on it, so without it only the n-independent checks are made.
        """
        # Here, not at the top: reading settings needs no numpy (rafting/formation/__init__.py).
        from rafting.formation import shapes
        from rafting.formation.graph import GRAPHS
        from rafting.formation.models import MODELS
        from rafting.formation.user_law import check_name, is_user_law

        if not isinstance(self.law, str) or (self.law not in LAWS and not is_user_law(self.law)):
            raise ValueError(f"law must be one of {', '.join(LAWS)} or \"package.module:function\", got {self.law!r}")
        if is_user_law(self.law) and check_name(self.law):
            raise ValueError(check_name(self.law))
        if self.shape not in shapes.SHAPES:
            raise ValueError(f"shape must be one of {', '.join(shapes.SHAPES)}, got {self.shape!r}")
        if self.dynamics not in MODELS:
            raise ValueError(f"dynamics must be one of {', '.join(MODELS)}, got {self.dynamics!r}")
        if self.control not in CONTROLS:
            raise ValueError(f"control must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        if self.graph not in GRAPHS:
            raise ValueError(f"graph must be one of {', '.join(GRAPHS)}, got {self.graph!r}")
        for name in ("k", "dt", "radius", "spacing", "v_max", "omega_max"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("spread", "damping"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not _is_real(self.heading) or not math.isfinite(self.heading):
            raise ValueError(f"heading must be a finite number of degrees, got {self.heading!r}")
        if not all(isinstance(p, tuple) and len(p) == 2 and all(_is_real(c) and math.isfinite(c) for c in p)
                   for p in self.points):
            raise ValueError(f"points must be a list of [x, y] pairs of finite numbers, got {self.points!r}")
        if self.shape == "points" and not self.points:
            raise ValueError('shape "points" needs points = [[x, y], ...], one per agent')
        if n_agents is not None and shapes.check(self, n_agents):
            raise ValueError(shapes.check(self, n_agents))
        if not (
            isinstance(self.center, tuple)
            and len(self.center) == 2
            and all(_is_real(c) and math.isfinite(c) for c in self.center)
        ):
            raise ValueError(f"center must be two finite numbers, got {self.center!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        self._check_stable(n_agents)

    def _check_stable(self, n_agents: int | None) -> None:
        # The goal law multiplies the gain by 1, the consensus law by λmax(L)
        # of the formation graph; every model is checked at 1 for either law,
        # for the single agent that has no neighbours. A user's law is the
        # user's to make stable: only that bound is checked for it.
        from rafting.formation.graph import lambda_max, max_stable_gain
        from rafting.formation.models import model

        dyn = model(self.dynamics)
        refusal = dyn.stable(self, 1.0)
        if refusal:
            raise ValueError(refusal)
        if self.law == "consensus" and n_agents is not None:
            lam = lambda_max(self.graph, n_agents)
            if dyn.stable(self, lam):
                if self.dynamics != "single":
                    raise ValueError(f"{dyn.stable(self, lam)} (the consensus law on a {self.graph} graph "
                                     f"of {n_agents} agents: λ = λmax(L))")
                kdt = self.k * self.dt
                bound = max_stable_gain(self.graph, n_agents, self.dt)
                hint = ""
                if self.graph == "complete" and kdt * lambda_max("ring", n_agents) < 2.0:
                    hint = ', or graph="ring"'
                raise ValueError(
                    f"unstable: the consensus law on a {self.graph} graph of {n_agents} agents "
                    f"needs k·dt < 2/λmax(L) = 2/{lam:g} = {2.0 / lam:g}, but k={self.k} and "
                    f"dt={self.dt} give k·dt={kdt:g}; use k < {bound:g} "
                    f"(e.g. k={_round_down(bound):g}){hint}"
                )

    def to_dict(self) -> dict[str, Any]:
        """The fields in their order (snapshots pack this dict: the order is
        part of their bytes).  Not `dataclasses.asdict`, whose deep copy was
        a tenth of a learner's work per frame (every digest packs a snapshot);
        every field is a scalar but the centre and the points."""
        d = {name: getattr(self, name) for name in _FIELD_NAMES}
        d["center"] = list(self.center)
        d["points"] = [list(p) for p in self.points]
        return d

    def snapshot_dict(self) -> dict[str, Any]:
        """to_dict without the fields added after the first snapshots (shape and
        dynamics onwards) where they hold their defaults: a swarm of the paper's
        kind keeps the snapshot bytes, so the digests, it always had."""
        d = self.to_dict()
        for name in _LATER_FIELDS:
            if d[name] == _DEFAULTS[name]:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FormationSettings:
        """Build from a mapping (TOML table, snapshot); unknown keys are an error, missing ones default."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown formation setting(s): {', '.join(map(str, unknown))}")
        return cls(**dict(data))


_FIELD_NAMES = tuple(f.name for f in fields(FormationSettings))
_LATER_FIELDS = _FIELD_NAMES[_FIELD_NAMES.index("shape"):]
_DEFAULTS = FormationSettings().to_dict()


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _round_down(bound: float) -> float:
    # A round gain comfortably inside the bound, for the error message.
    return math.floor(bound * 0.9 * 100) / 100 or bound / 2
