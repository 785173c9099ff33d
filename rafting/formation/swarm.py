"""The replicated state machine: the swarm's integrator, fed by committed entries.

State: the frame counter, the agent ids (ascending), their positions (n×2
float64) and the dynamics model's extra columns (velocities or headings,
models/), the shape (in the settings: a reshape replaces it), the
fingerprint of a user's law, which of them are in the formation, the inputs collected for the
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

A node whose copy of a user's law differs from the one the swarm was set up
with (the fingerprint in init, user_law.py) is `halted`: it applies nothing
from then on, and its node stops (rafting/agent/machine.py).

The controller side (control.py: `goals`, `control_inputs`, `agent_input`,
`next_*_command`, `rows`) reads only this committed state.
"""

from __future__ import annotations

import hashlib
from typing import Any, Callable

import numpy as np

from rafting.formation import commands as cmds
from rafting.formation import wire
from rafting.formation.changes import FormationChanges
from rafting.formation.control import Controller
from rafting.formation.models import model
from rafting.formation.outcome import Outcome
from rafting.formation.settings import FormationSettings
from rafting.formation.user_law import LawError, UserLaw, is_user_law, load

_SNAPSHOT_VERSION = 2
_READABLE_VERSIONS = (1, 2)  # version 1: single integrator, no law fingerprint


class SnapshotError(ValueError):
    """Bytes that are not a snapshot of a swarm."""


class Swarm(FormationChanges, Controller):
    def __init__(self, settings: FormationSettings | None = None) -> None:
        settings = settings or FormationSettings()
        settings.validate()
        self._settings = settings
        self._model = model(settings.dynamics)
        self._law: UserLaw | None = None
        self._law_problem = ""
        if is_user_law(settings.law):
            try:
                self._law = load(settings.law)
            except LawError as exc:
                self._law_problem = str(exc)
        self._law_fp = ""  # the fingerprint the swarm was set up with (init)
        self._halted = ""
        self._initialized = False
        self._frame = 0
        self._epoch = 0
        self._agents: tuple[int, ...] = ()
        self._positions = np.zeros((0, 2), dtype=np.float64)
        self._extra = self._model.rest(0)
        self._formation: tuple[int, ...] = ()
        self._pending: dict[int, np.ndarray] = {}
        self._digest: str | None = None  # of this state, once asked for (see digest)
        self._settings_packed: tuple[FormationSettings, dict] | None = None
        self._handlers: dict[type, Callable[[Any], Outcome]] = {
            cmds.Init: self._init,
            cmds.Step: self._step,
            cmds.Input: self._input,
            cmds.Close: self._close,
            cmds.SetFormation: self._set_formation,
            cmds.AddAgent: self._add,
            cmds.RemoveAgent: self._remove,
            cmds.Reshape: self._reshape,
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
    def extra(self) -> np.ndarray:
        """n×c copy of the dynamics model's extra state (vx, vy or theta), row i for agents[i]."""
        return self._extra.copy()

    @property
    def law_fingerprint(self) -> str | None:
        """This node's fingerprint of its law ("" for a built-in one, None if it cannot be loaded)."""
        if self._law is not None:
            return self._law.fingerprint
        return None if self._law_problem else ""

    @property
    def halted(self) -> str:
        """Why this node must not apply anything more ("" while it may)."""
        return self._halted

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
        if self._halted:
            return Outcome(kind, False, f"halted: {self._halted}")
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
        mismatch = self._law_mismatch(c.law)
        if mismatch:
            self._halted = mismatch
            return Outcome("init", False, mismatch)
        refusal = self._unstable(len(c.agents))
        if refusal:
            return Outcome("init", False, refusal)
        width = len(self._model.COLUMNS)
        if c.extra.shape != (len(c.agents), width):
            return Outcome("init", False, f"init carries {c.extra.shape[1]} state column(s) beyond the position, "
                                          f"the {self._settings.dynamics} model has {width}")
        self._extra = np.array(c.extra, dtype=np.float64)
        self._law_fp = c.law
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
        # The model's step (single: x ← x + u·dt, multiply then add, as the reference).
        self._positions, self._extra = self._model.step(self._positions, self._extra, c.inputs, self._settings)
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
        self._positions, self._extra = self._model.step(self._positions, self._extra, u, self._settings)
        self._frame = c.frame
        self._pending = {}
        detail = f"frame {c.frame}" + (f", no input from {missing}" if missing else "")
        return Outcome("close", True, detail)

    def _law_mismatch(self, fingerprint: str) -> str:
        """Why this node must not follow a swarm set up with the law of
        `fingerprint` ("" if its own copy is the same)."""
        local = self.law_fingerprint
        if local == fingerprint:
            return ""
        name = self._settings.law
        if local is None:
            return f"law {name}: the swarm runs fingerprint {fingerprint}, this node cannot load it: {self._law_problem}"
        return (f"law {name}: the swarm runs fingerprint {fingerprint or '(built-in)'}, this node's copy has "
                f"{local or '(built-in)'}; it stops rather than diverge")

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
        # Version 1 (the paper's single integrator, no user law) keeps its bytes.
        later = {"law": self._law_fp, "extra": wire.array_to_bytes(self._extra)} if self._law_fp or self._extra.size else {}
        return wire.pack({
            "v": _SNAPSHOT_VERSION if later else 1,
            "settings": self._settings_dict(),
            **later,
            "initialized": self._initialized,
            "frame": self._frame,
            "epoch": self._epoch,
            "agents": list(self._agents),
            "positions": wire.array_to_bytes(self._positions),
            "formation": list(self._formation),
            "pending": [[a, wire.array_to_bytes(self._pending[a])] for a in sorted(self._pending)],
        })

    def _settings_dict(self) -> dict:
        """The settings' snapshot dict, made once per settings object (every
        digest packs a snapshot; a reshape replaces the settings)."""
        cached = self._settings_packed
        if cached is None or cached[0] is not self._settings:
            cached = self._settings_packed = (self._settings, self._settings.snapshot_dict())
        return cached[1]

    @classmethod
    def restore(cls, data: bytes) -> Swarm:
        """A swarm in exactly the snapshotted state (its settings included); SnapshotError if corrupt."""
        try:
            d = wire.unpack(data)
            if not isinstance(d, dict) or d.get("v") not in _READABLE_VERSIONS:
                raise SnapshotError(f"not a swarm snapshot of version {' or '.join(map(str, _READABLE_VERSIONS))}")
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
            width = len(swarm._model.COLUMNS)
            if "extra" in d or d["v"] >= 2:
                swarm._extra = np.array(wire.bytes_to_array(d["extra"], (len(agents), width), "snapshot extra"),
                                        dtype=np.float64)
                if not isinstance(d["law"], str):
                    raise SnapshotError("snapshot law fingerprint is not a string")
                swarm._law_fp = d["law"]
            else:
                swarm._extra = swarm._model.rest(len(agents))
            if swarm._initialized:
                swarm._halted = swarm._law_mismatch(swarm._law_fp)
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
                f"formation={list(self._formation)}, law={self._settings.law!r}, "
                f"shape={self._settings.shape!r}, dynamics={self._settings.dynamics!r})")
