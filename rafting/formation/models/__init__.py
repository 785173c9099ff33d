"""Agent dynamics: each model owns its extra state columns, its step and its
exact reference.

The replicated state of an agent is its position (x, y) and the model's
extra columns: none for the single integrator, (vx, vy) for the double
integrator, (theta,) for the unicycle. A control law gives every agent a
planar input u (a velocity for the single integrator, an acceleration for
the double, a desired velocity that the unicycle's go-to-goal mapping turns
into its own inputs v and ω); `actuate` makes the entry's inputs of it from
the committed state, `step` advances the state by one frame when the entry
is applied, and `reference_step` is the same frame written out scalar by
scalar, independently, for rafting/formation/reference.py. Every float
operation is an IEEE one in a fixed order and every trigonometric call is
a scalar libm call, so all nodes and the reference get the same bits.

`stable(s, lam)` says why a gain would let the formation error grow ("" if
it would not), naming a gain that works; lam is the eigenvalue the law
multiplies k by (1 for goal tracking, λmax(L) for the consensus law).
"""

from __future__ import annotations

from types import ModuleType

from rafting.formation.models import double, single, unicycle

MODELS: dict[str, ModuleType] = {"single": single, "double": double, "unicycle": unicycle}


def model(name: str) -> ModuleType:
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"dynamics must be one of {', '.join(MODELS)}, got {name!r}") from None


__all__ = ["MODELS", "model"]
