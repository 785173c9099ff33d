"""The controller side of the swarm: goals, control inputs and the commands
that advance time, computed from the committed state only (swarm.py holds
that state; `Swarm` is built on this mixin).

Every node asks for its goals every frame (positions.csv's goal columns) and
a leader for every agent's input.  Under the goal law the goals depend on
the formation alone, not on the positions, so they are computed once per
formation: the agents and the formation are tuples that every init, join,
leave and formation change replaces, so while both are the very same
objects the goals are the same (a reshape replaces the settings, which
the cache compares too).  Caching changes no bit: the same operations run
on the same values, only less often.

A law gives each agent of the formation a planar input u; the dynamics
model's `actuate` makes the entry's inputs of it (the unicycle's v and ω).
A user's law (user_law.py) is called with keyword arguments; when it raises
or returns the wrong thing, `control_inputs` raises its LawError, the same
on every node, and the leader proposes no step: the swarm holds.
"""

from __future__ import annotations

import numpy as np

from types import ModuleType

from rafting.formation import commands as cmds
from rafting.formation import laws, shapes
from rafting.formation.graph import laplacian
from rafting.formation.settings import FormationSettings
from rafting.formation.user_law import LawError, UserLaw


class Controller:
    _settings: FormationSettings
    _frame: int
    _epoch: int
    _agents: tuple[int, ...]
    _formation: tuple[int, ...]
    _positions: np.ndarray
    _extra: np.ndarray
    _model: ModuleType
    _law: UserLaw | None
    _rows_of: tuple[tuple[int, ...], tuple[int, ...], list[int]] | None = None
    _goals_of: tuple[tuple[int, ...], tuple[int, ...], FormationSettings, np.ndarray] | None = None

    def _index(self, agent: int) -> int: ...  # swarm.py

    def goals(self) -> np.ndarray:
        """n×2 goal of each agent; NaN for agents outside the formation.

        Goal law (and a user's): the shape's points. Consensus law: the shape moved
        onto the formation's centroid, which the law keeps fixed, i.e. the
        point the agent converges to.
        """
        return self._goals().copy()

    def _goals(self) -> np.ndarray:
        """goals(), read-only: under the goal law the same array while the formation stays."""
        cached = self._goals_of
        s = self._settings
        if cached is not None and cached[0] is self._agents and cached[1] is self._formation and cached[2] is s:
            return cached[3]
        g = np.full_like(self._positions, np.nan)
        idx = self._formation_rows()
        if len(idx):
            star = shapes.goals(s, len(idx))
            if s.law == "consensus":
                star = star - star.mean(axis=0) + self._positions[idx].mean(axis=0)
            g[idx] = star
        g.setflags(write=False)
        if s.law != "consensus":
            self._goals_of = (self._agents, self._formation, s, g)
        return g

    def errors(self) -> np.ndarray:
        """‖x_i − g_i‖ per agent (NaN outside the formation)."""
        return np.linalg.norm(self._positions - self._goals(), axis=1)

    def control_inputs(self) -> np.ndarray:
        """n×2 inputs u from the committed state; zero for agents outside the formation."""
        u = np.zeros_like(self._positions)
        idx = self._formation_rows()
        if not len(idx):
            return u
        s = self._settings
        x = self._positions[idx]
        star = shapes.goals(s, len(idx))
        if s.law == "goal":
            planar = laws.goal_tracking(x, star, s.k)
        elif s.law == "consensus":
            planar = laws.consensus(x, star, laplacian(s.graph, len(idx)), s.k)
        else:
            planar = self._user_input(idx, x, star)
        u[idx] = self._model.actuate(planar, x, self._extra[idx], s)
        return u

    def _user_input(self, idx: list[int], x: np.ndarray, goals: np.ndarray) -> np.ndarray:
        s, law = self._settings, self._law
        if law is None:
            raise LawError(f"law {s.law} is not loaded on this node")
        kwargs = {"x": x.copy(), "goals": np.array(goals), "k": s.k, "dt": s.dt,
                  "laplacian": laplacian(s.graph, len(idx))}
        extra = self._extra[idx]
        if s.dynamics == "double":
            kwargs["v"] = extra.copy()
        elif s.dynamics == "unicycle":
            kwargs["theta"] = extra[:, 0].copy()
        return law(self._frame + 1, **kwargs)

    def agent_input(self, agent: int) -> np.ndarray:
        """This agent's own u (the same bits as its row of control_inputs)."""
        return self.control_inputs()[self._index(agent)]

    def next_step_command(self) -> bytes:
        """Leader control: the step to the next frame, computed from this state."""
        return cmds.step_command(self._frame + 1, self._epoch, self.control_inputs())

    def next_input_command(self, agent: int) -> bytes:
        """Agent control: `agent`'s input for the next frame."""
        return cmds.input_command(self._frame + 1, self._epoch, agent, self.agent_input(agent))

    def next_close_command(self) -> bytes:
        """Agent control: close the next frame with whatever inputs have arrived."""
        return cmds.close_command(self._frame + 1, self._epoch)

    def rows(self, only: int | None = None) -> list[tuple]:
        """positions.csv rows for the current frame (the columns of
        rafting/records's PositionRow, in its order, then the dynamics
        model's extra columns), one per
        agent -- or only agent `only`'s, with the same bits as its row among
        all (the same array operations, on its slice), at the cost of one."""
        g = self._goals()
        agents, x, z = self._agents, self._positions, self._extra
        if only is not None:
            i = self._index(only)
            agents, x, g, z = (only,), x[i:i + 1], g[i:i + 1], z[i:i + 1]
        e = np.linalg.norm(x - g, axis=1)  # errors(), row by row
        if not z.shape[1]:  # the single integrator: the columns of before
            return [
                (self._frame, a, xi[0], xi[1], gi[0], gi[1], ei)
                for a, xi, gi, ei in zip(agents, x.tolist(), g.tolist(), e.tolist())
            ]
        # The model's extra state (vx, vy or theta) after the columns of before.
        return [
            (self._frame, a, xi[0], xi[1], gi[0], gi[1], ei, *zi)
            for a, xi, gi, ei, zi in zip(agents, x.tolist(), g.tolist(), e.tolist(), z.tolist())
        ]

    def _formation_rows(self) -> list[int]:
        """The formation's rows among the agents', in rank order (formation
        and agents are both ascending); computed once per formation."""
        cached = self._rows_of
        if cached is not None and cached[0] is self._agents and cached[1] is self._formation:
            return cached[2]
        row = {a: i for i, a in enumerate(self._agents)}  # linear, not a search per agent
        rows = [row[a] for a in self._formation]
        self._rows_of = (self._agents, self._formation, rows)
        return rows
