"""check's trajectory replay: every frame of the run is the model's step of
the frame before it, recomputed here from the recorded state alone.

For each pair of consecutive frames, each agent's recorded state at frame f
(its position, and the model's extra state, cluster/record/model_state.py)
and its goal at frame f + 1 (the goals the step was computed for: a
formation change or reshape comes before the step it voids) give its input
-- goal tracking k(g - x), or the consensus sum over the formation's other
agents -- and the model's own reference step (rafting/formation/models)
gives its state at f + 1, which must be what the nodes recorded. Under the
goal law that is exact, bit for bit: the same operations on the same bits.
The consensus law's offsets are read from the goals' differences, which
round differently from the shape's, so it is held to 1e-9. An agent outside
the formation gets no input; under agent control an agent whose input did
not arrive gets none either, so either state is its step. A user's law is
not replayed (its module is the user's, and need not be importable here).
"""

from __future__ import annotations

import math

from cluster.record.trajectory import NodeView, in_formation
from rafting.formation.graph import laplacian
from rafting.formation.models import model
from rafting.formation.user_law import is_user_law

NAME = "trajectory replay"
SHOWN = 5


def verdict(out, run, view: NodeView) -> None:
    """The replay verdict into `out` (check.py's Verdicts)."""
    s = run.settings().formation
    if is_user_law(s.law):
        out.skipped(NAME, f"{NAME}: a user's law ({s.law}) is not replayed")
        return
    cols, state = run.model_state
    dyn = model(s.dynamics)
    exact = s.law == "goal"
    checked, bad = 0, []
    for f in sorted(view.frames):
        after = view.frames.get(f + 1)
        if after is None:
            continue
        before = view.frames[f]
        members = [a for a in sorted(after) if in_formation(after[a].numbers) and a in before]
        inputs = _inputs(s, before, after, members)
        for agent, row in sorted(after.items()):
            if agent not in before:
                continue  # it joined in between
            x0 = list(before[agent].numbers[:2])
            z0, z1 = _extra(state, cols, f, agent), _extra(state, cols, f + 1, agent)
            if z0 is None or z1 is None:
                continue  # a file without the model's columns (cut short, or older)
            got = list(row.numbers[:2]) + z1
            options = [inputs.get(agent, [0.0, 0.0])]
            if s.control == "agents" and agent in inputs:
                options.append([0.0, 0.0])  # its input did not arrive
            steps = [sum(dyn.reference_step(x0, z0, u, s), []) for u in options]
            checked += 1
            if not any(_same(step, got, exact) for step in steps):
                bad.append((f + 1, agent, steps[0], got))
    what = (f"every frame is the {s.dynamics} model's step of the frame before it under the {s.law} law "
            f"({'bit for bit' if exact else 'within 1e-9'})")
    if not checked:
        out.skipped(NAME, f"{NAME}: no consecutive frames to replay")
    elif bad:
        shown = "; ".join(f"frame {f} agent {a}: {_nums(got)} recorded, {_nums(want)} replayed"
                          for f, a, want, got in bad[:SHOWN])
        out.failed(NAME, f"{what}: {len(bad)} of {checked} agent-frames differ: {shown}")
    else:
        out.passed(NAME, f"{what}: {checked} agent-frames replayed")


def _inputs(s, before, after, members: list[int]) -> dict[int, list[float]]:
    """Each formation member's input for the step to the next frame."""
    x = {a: list(before[a].numbers[:2]) for a in members}
    g = {a: list(after[a].numbers[2:4]) for a in members}
    if s.law == "goal":
        return {a: [s.k * (g[a][0] - x[a][0]), s.k * (g[a][1] - x[a][1])] for a in members}
    lap = laplacian(s.graph, len(members))
    out = {}
    for r, i in enumerate(members):
        acc = [0.0, 0.0]
        for q, j in enumerate(members):
            if q != r:
                for d in (0, 1):
                    acc[d] = acc[d] + lap[r][q] * ((x[j][d] - x[i][d]) - (g[j][d] - g[i][d]))
        out[i] = [(-s.k) * acc[0], (-s.k) * acc[1]]
    return out


def _extra(state, cols, frame: int, agent: int) -> list[float] | None:
    if not cols:
        return []
    values = state.get((frame, agent))
    try:
        return [float(v) for v in values] if values is not None else None
    except ValueError:
        return None


def _same(a: list[float], b: list[float], exact: bool) -> bool:
    if exact:
        return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))
    return all(abs(x - y) <= 1e-9 * max(1.0, abs(y)) for x, y in zip(a, b))


def _nums(values) -> str:
    return "(" + ", ".join(f"{v:.17g}" for v in values) + ")"
