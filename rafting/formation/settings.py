"""The formation's settings: which law, its gain and step, the polygon, the seed.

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

from rafting.formation.graph import GRAPHS, lambda_max, max_stable_gain

LAWS = ("goal", "consensus")
CONTROLS = ("leader", "agents")


@dataclass(frozen=True)
class FormationSettings:
    law: str = "goal"
    """Control law: "goal" (u_i = k(g_i - x_i)) or "consensus" (the paper's u_i = -k Σ_j L_ij e_ij)."""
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

    def __post_init__(self) -> None:
        # TOML and msgpack hand back lists; keep the field hashable and comparable.
        if isinstance(self.center, list):
            object.__setattr__(self, "center", tuple(self.center))

    def validate(self, n_agents: int | None = None) -> None:
        """Raise ValueError unless the settings are usable and the law is stable.

        n_agents is the number of agents in the formation; the consensus bound
        depends on it, so without it only the n-independent checks are made.
        """
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {', '.join(LAWS)}, got {self.law!r}")
        if self.control not in CONTROLS:
            raise ValueError(f"control must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        if self.graph not in GRAPHS:
            raise ValueError(f"graph must be one of {', '.join(GRAPHS)}, got {self.graph!r}")
        for name in ("k", "dt", "radius"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not _is_real(self.spread) or not math.isfinite(self.spread) or self.spread < 0:
            raise ValueError(f"spread must be a finite number >= 0, got {self.spread!r}")
        if not (
            isinstance(self.center, tuple)
            and len(self.center) == 2
            and all(_is_real(c) and math.isfinite(c) for c in self.center)
        ):
            raise ValueError(f"center must be two finite numbers, got {self.center!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        kdt = self.k * self.dt
        # The goal law's error multiplier is 1 - k·dt; both laws need it for the
        # single agent that has no neighbours, so it is checked for either law.
        if not kdt < 2.0:
            raise ValueError(
                f"unstable: goal tracking needs 0 < k·dt < 2, but k={self.k} and dt={self.dt} "
                f"give k·dt={kdt:g}; use k < {2.0 / self.dt:g}"
            )
        if self.law == "consensus" and n_agents is not None:
            lam = lambda_max(self.graph, n_agents)
            if not kdt * lam < 2.0:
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
        every field is a scalar but the centre."""
        d = {name: getattr(self, name) for name in _FIELD_NAMES}
        d["center"] = list(self.center)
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


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _round_down(bound: float) -> float:
    # A round gain comfortably inside the bound, for the error message.
    return math.floor(bound * 0.9 * 100) / 100 or bound / 2
