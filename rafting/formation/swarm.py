"""The replicated state machine: the swarm's integrator, fed by committed entries.

State: the frame counter, the agent ids (ascending), their positions (n×2
float64), which of them are in the formation, the inputs collected for the
open frame (agent control) and an `epoch` that every init, join, leave and
formation change bumps. `apply` is a pure function of (state, command):
numpy's elementwise float64 add and multiply are correctly rounded IEEE
operations, so the same commands in the same order give the same bits on
every node. Raft decides the order; this module never sees a term.

Time moves only by a step (leader control) or a close (agent control) for
exactly the next frame, computed at the current epoch. Anything else — a
duplicate after a leader change, a step computed before a formation change,
bytes that are not a command at all — is ignored, leaves the state as it
was, and is reported in the returned Outcome: a node must never crash on
an entry it has already committed.

The controller side (control.py: `goals`, `control_inputs`, `agent_input`,
`next_*_command`, `rows`) reads only this committed state.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from rafting.formation import commands as cmds
from rafting.formation import wire
from rafting.formation.control import Controller
from rafting.formation.settings import FormationSettings

_SNAPSHOT_VERSION = 1


class SnapshotError(ValueError):
    """Bytes that are not a snapshot of a swarm."""


@dataclass(frozen=True)
class Outcome:
    """What apply did with one command: kind is its tag ("invalid" if unreadable)."""

    kind: str
    applied: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.applied


class Swarm(Controller):
    def __init__(self, settings: FormationSettings | None = None) -> None:
        settings = settings or FormationSettings()
        settings.validate()
        self._settings = settings
        self._initialized = False
        self._frame = 0
        self._epoch = 0
        self._agents: tuple[int, ...] = ()
        self._positions = np.zeros((0, 2), dtype=np.float64)
        self._formation: tuple[int, ...] = ()
        self._pending: dict[int, np.ndarray] = {}
        self._digest: str | None = None  # of this state, once asked for (see digest)
        self._handlers: dict[type, Callable[[Any], Outcome]] = {
            cmds.Init: self._init,
            cmds.Step: self._step,
            cmds.Input: self._input,
            cmds.Close: self._close,
            cmds.SetFormation: self._set_formation,
            cmds.AddAgent: self._add,
            cmds.RemoveAgent: self._remove,
        }

    # ---- read-only views ------------------------------------------------------

    @property
    def settings(self) -> FormationSettings:
        return self._settings

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def frame(self) -> int:
        return self._frame

    @property
    def epoch(self) -> int:
        return self._epoch

    @property
    def agents(self) -> tuple[int, ...]:
        return self._agents

    @property
    def formation(self) -> tuple[int, ...]:
        """Agents in the formation, ascending (their rank order)."""
        return self._formation

    @property
    def positions(self) -> np.ndarray:
        """n×2 copy, row i for agents[i]."""
        return self._positions.copy()

    @property
    def pending(self) -> dict[int, np.ndarray]:
        """Agent control: inputs collected for frame + 1 (copies)."""
        return {a: u.copy() for a, u in self._pending.items()}

    def position(self, agent: int) -> np.ndarray:
        return self._positions[self._index(agent)].copy()

    def rank(self, agent: int) -> int:
        """The agent's vertex number in the current polygon."""
        try:
            return self._formation.index(agent)
        except ValueError:
            raise KeyError(f"agent {agent} is not in the formation") from None

    # ---- applying committed entries ------------------------------------------

    def apply(self, data: bytes) -> Outcome:
        """Apply one committed entry; never raises, whatever the bytes."""
        try:
            cmd = cmds.decode(data)
        except wire.WireError as exc:
            return Outcome("invalid", False, str(exc))
        kind = cmds.tag(cmd)
        try:
            outcome = self._handlers[type(cmd)](cmd)
        except Exception as exc:  # a bug, not bad input; handlers assign state last
            self._digest = None  # (a bug may have assigned some of it: hash afresh)
            return Outcome(kind, False, f"internal error: {type(exc).__name__}: {exc}")
        if outcome.applied:
            self._digest = None  # a command that was refused left the state as it was
        return outcome

    def _init(self, c: cmds.Init) -> Outcome:
        if self._initialized:
            # A new leader may re-propose init if unsure it committed.
            return Outcome("init", False, "already initialized")
        refusal = self._unstable(len(c.agents))
        if refusal:
            return Outcome("init", False, refusal)
        self._agents = c.agents
        self._positions = np.array(c.positions, dtype=np.float64)
        self._formation = c.agents
        self._frame = 0
        self._bump()
        self._initialized = True
        return Outcome("init", True, f"{len(c.agents)} agents")

    def _step(self, c: cmds.Step) -> Outcome:
        refusal = self._check_time("step", "leader", c.frame, c.epoch)
        if refusal is not None:  # an Outcome that was not applied is falsy
            return refusal
        if c.inputs.shape != self._positions.shape:
            return Outcome("step", False, f"inputs for {c.inputs.shape[0]} agents, swarm has {len(self._agents)}")
        # x ← x + u·dt: multiply, then add — the reference does the same two roundings.
        self._positions = self._positions + c.inputs * self._settings.dt
        self._frame = c.frame
        return Outcome("step", True, f"frame {c.frame}")

    def _input(self, c: cmds.Input) -> Outcome:
        refusal = self._check_time("input", "agents", c.frame, c.epoch)
        if refusal is not None:  # an Outcome that was not applied is falsy
            return refusal
        if c.agent not in self._agents:
            return Outcome("input", False, f"unknown agent {c.agent}")
        if c.agent in self._pending:
            # First one wins, on every node alike; a retry after a leader change is a duplicate.
            return Outcome("input", False, f"duplicate input of agent {c.agent} for frame {c.frame}")
        self._pending[c.agent] = np.array(c.u, dtype=np.float64)
        return Outcome("input", True, f"agent {c.agent} frame {c.frame}")

    def _close(self, c: cmds.Close) -> Outcome:
        refusal = self._check_time("close", "agents", c.frame, c.epoch)
        if refusal is not None:  # an Outcome that was not applied is falsy
            return refusal
        # An agent whose update did not arrive (its process is down) stays put.
        u = np.zeros_like(self._positions)
        for i, agent in enumerate(self._agents):
            if agent in self._pending:
                u[i] = self._pending[agent]
        missing = [a for a in self._agents if a not in self._pending]
        self._positions = self._positions + u * self._settings.dt
        self._frame = c.frame
        self._pending = {}
        detail = f"frame {c.frame}" + (f", no input from {missing}" if missing else "")
        return Outcome("close", True, detail)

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
        self._agents = self._agents[:at] + self._agents[at + 1:]
        self._formation = tuple(a for a in self._formation if a != c.agent)
        self._bump()
        return Outcome("remove", True, f"agent {c.agent}")

    def _check_time(self, kind: str, control: str, frame: int, epoch: int) -> Outcome | None:
        if not self._initialized:
            return Outcome(kind, False, "not initialized")
        if self._settings.control != control:
            return Outcome(kind, False, f"{kind} is not used under {self._settings.control} control")
        if frame != self._frame + 1:
            what = "stale" if frame <= self._frame else "future"
            return Outcome(kind, False, f"{what} frame {frame} (current frame {self._frame})")
        if epoch != self._epoch:
            # Computed from a state before a join, leave or formation change.
            return Outcome(kind, False, f"stale epoch {epoch} (current epoch {self._epoch})")
        return None

    def _unstable(self, n: int) -> str:
        try:
            self._settings.validate(n)
        except ValueError as exc:
            return str(exc)
        return ""

    def _bump(self) -> None:
        # Inputs collected for the open frame were computed from the old state.
        self._epoch += 1
        self._pending = {}

    def _index(self, agent: int) -> int:
        try:
            return self._agents.index(agent)
        except ValueError:
            raise KeyError(f"unknown agent {agent}") from None

    # ---- snapshots ------------------------------------------------------------

    def snapshot(self) -> bytes:
        """The whole replicated state; equal states give equal bytes."""
        return wire.pack({
            "v": _SNAPSHOT_VERSION,
            "settings": self._settings.to_dict(),
            "initialized": self._initialized,
            "frame": self._frame,
            "epoch": self._epoch,
            "agents": list(self._agents),
            "positions": wire.array_to_bytes(self._positions),
            "formation": list(self._formation),
            "pending": [[a, wire.array_to_bytes(self._pending[a])] for a in sorted(self._pending)],
        })

    @classmethod
    def restore(cls, data: bytes) -> Swarm:
        """A swarm in exactly the snapshotted state (its settings included); SnapshotError if corrupt."""
        try:
            d = wire.unpack(data)
            if not isinstance(d, dict) or d.get("v") != _SNAPSHOT_VERSION:
                raise SnapshotError("not a version-1 swarm snapshot")
            swarm = cls(FormationSettings.from_dict(d["settings"]))
            agents = cmds.check_ids(d["agents"], "snapshot agents")
            formation = cmds.check_ids(d["formation"], "snapshot formation")
            if not set(formation) <= set(agents):
                raise SnapshotError("snapshot formation names unknown agents")
            if not isinstance(d["initialized"], bool):
                raise SnapshotError("snapshot initialized flag is not a boolean")
            pending: dict[int, np.ndarray] = {}
            for a, u in d["pending"]:
                if cmds.check_int(a, "snapshot pending agent") not in agents:
                    raise SnapshotError("snapshot pending input of an unknown agent")
                pending[a] = np.array(wire.bytes_to_array(u, (2,), "snapshot pending"), dtype=np.float64)
            swarm._initialized = d["initialized"]
            swarm._frame = cmds.check_int(d["frame"], "snapshot frame")
            swarm._epoch = cmds.check_int(d["epoch"], "snapshot epoch")
            swarm._agents = agents
            swarm._positions = np.array(
                wire.bytes_to_array(d["positions"], (len(agents), 2), "snapshot positions"), dtype=np.float64
            )
            swarm._formation = formation
            swarm._pending = pending
            return swarm
        except SnapshotError:
            raise
        except Exception as exc:  # KeyError, TypeError, WireError, bad settings ...
            raise SnapshotError(f"corrupt swarm snapshot: {type(exc).__name__}: {exc}") from None

    def digest(self) -> str:
        """Short hash of the state, for comparing nodes' views (applied.csv):
        of the snapshot's bytes, kept until a command changes the state (every
        node writes one for every entry it applies)."""
        if self._digest is None:
            self._digest = hashlib.blake2b(self.snapshot(), digest_size=8).hexdigest()
        return self._digest

    def __repr__(self) -> str:
        return (f"Swarm(frame={self._frame}, epoch={self._epoch}, agents={list(self._agents)}, "
                f"formation={list(self._formation)}, law={self._settings.law!r})")
