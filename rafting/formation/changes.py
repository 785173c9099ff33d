"""The swarm's formation changes: who is in the formation (set, add, remove)
and its shape (reshape), each a committed entry applied by `Swarm.apply`
(swarm.py, which is built on this mixin). Each bumps the epoch, so a step
computed before the change and committed after it is stale; a change that
changes nothing is refused without a bump, so a retried change cannot void
the frame in flight.
"""

from __future__ import annotations

import dataclasses
from types import ModuleType

import numpy as np

from rafting.formation import commands as cmds
from rafting.formation.outcome import Outcome
from rafting.formation.settings import FormationSettings


class FormationChanges:
    _settings: FormationSettings
    _model: ModuleType
    _initialized: bool
    _agents: tuple[int, ...]
    _formation: tuple[int, ...]
    _positions: np.ndarray
    _extra: np.ndarray

    def _unstable(self, n: int) -> str: ...  # swarm.py

    def _bump(self) -> None: ...  # swarm.py

    def _set_formation(self, c: cmds.SetFormation) -> Outcome:
        if not self._initialized:
            return Outcome("formation", False, "not initialized")
        unknown = [a for a in c.agents if a not in self._agents]
        if unknown:
            return Outcome("formation", False, f"unknown agents {unknown}")
        if c.agents == self._formation:
            # Idempotent, and no epoch bump: a retried change must not void the frame in flight.
            return Outcome("formation", False, "unchanged")
        refusal = self._unstable(len(c.agents))
        if refusal:
            return Outcome("formation", False, refusal)
        self._formation = c.agents
        self._bump()
        return Outcome("formation", True, f"formation {list(c.agents)}")

    def _add(self, c: cmds.AddAgent) -> Outcome:
        if not self._initialized:
            return Outcome("add", False, "not initialized")
        if c.agent in self._agents:
            return Outcome("add", False, f"agent {c.agent} already present")
        formation = tuple(sorted(self._formation + (c.agent,))) if c.in_formation else self._formation
        refusal = self._unstable(len(formation))
        if refusal:
            return Outcome("add", False, refusal)
        at = sum(1 for a in self._agents if a < c.agent)
        self._positions = np.insert(self._positions, at, c.position, axis=0)
        self._extra = np.insert(self._extra, at, self._model.rest(1), axis=0)
        self._agents = self._agents[:at] + (c.agent,) + self._agents[at:]
        self._formation = formation
        self._bump()
        return Outcome("add", True, f"agent {c.agent}")

    def _remove(self, c: cmds.RemoveAgent) -> Outcome:
        if not self._initialized:
            return Outcome("remove", False, "not initialized")
        if c.agent not in self._agents:
            return Outcome("remove", False, f"unknown agent {c.agent}")
        at = self._agents.index(c.agent)
        self._positions = np.delete(self._positions, at, axis=0)
        self._extra = np.delete(self._extra, at, axis=0)
        self._agents = self._agents[:at] + self._agents[at + 1:]
        self._formation = tuple(a for a in self._formation if a != c.agent)
        self._bump()
        return Outcome("remove", True, f"agent {c.agent}")

    def _reshape(self, c: cmds.Reshape) -> Outcome:
        if not self._initialized:
            return Outcome("reshape", False, "not initialized")
        points = tuple((float(p[0]), float(p[1])) for p in c.points.tolist())
        try:
            settings = dataclasses.replace(self._settings, shape=c.shape, spacing=c.spacing, heading=c.heading,
                                           points=points)
            settings.validate(len(self._formation))
        except ValueError as exc:
            return Outcome("reshape", False, str(exc))
        if settings == self._settings:
            return Outcome("reshape", False, "unchanged")  # no epoch bump, as for a formation change
        self._settings = settings
        self._bump()
        return Outcome("reshape", True, f"shape {c.shape}")
