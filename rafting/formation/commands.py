"""The commands that drive the replicated swarm, and the helpers that build them.

Every change to the swarm's state is one of these, proposed to Raft as
bytes and applied by `Swarm.apply` on every node once committed. A command
that advances time names the state it was computed from — the frame it
advances to and the swarm's `epoch`, which every membership or formation
change bumps — so a step computed before a leader change or a formation
change, and committed after it, is recognised as stale and ignored rather
than applied twice or to the wrong goals (the design: "each frame is
computed from the committed state of the frame before it").

Wire form: a msgpack array [tag, field, ...]; float arrays as float64 bytes.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any, Iterable, Sequence, Union

import numpy as np

from rafting.formation import wire
from rafting.formation.models import model
from rafting.formation.settings import FormationSettings
from rafting.formation.wire import WireError

_MAX_ID = (1 << 63) - 1


@dataclass(frozen=True, eq=False)
class Init:
    """The swarm's agents (ascending ids), initial positions and the dynamics
    model's extra state (n×0, n×2 velocities or n×1 headings); all start in
    the formation. `law` is the fingerprint of a user's law ("" for a built-in
    one): a node whose copy differs stops (swarm.py)."""

    agents: tuple[int, ...]
    positions: np.ndarray
    extra: np.ndarray
    law: str = ""


@dataclass(frozen=True, eq=False)
class Step:
    """Leader control: advance to `frame` with input row i for the i-th agent by id."""

    frame: int
    epoch: int
    inputs: np.ndarray


@dataclass(frozen=True, eq=False)
class Input:
    """Agent control: `agent`'s own input for `frame`, held until the frame is closed."""

    frame: int
    epoch: int
    agent: int
    u: np.ndarray


@dataclass(frozen=True)
class Close:
    """Agent control: the leader closes `frame` with the inputs that arrived."""

    frame: int
    epoch: int


@dataclass(frozen=True)
class SetFormation:
    """Exactly these agents (ascending ids) are in the formation; the rest hold still."""

    agents: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class AddAgent:
    """A new agent joins the swarm at `position` (Scenario G)."""

    agent: int
    position: np.ndarray
    in_formation: bool = True


@dataclass(frozen=True)
class RemoveAgent:
    """The agent leaves the swarm altogether (it is no longer tracked)."""

    agent: int


@dataclass(frozen=True, eq=False)
class Reshape:
    """The formation takes this shape (the shape settings: rafting/formation/shapes)."""

    shape: str
    spacing: float
    heading: float
    points: np.ndarray  # m×2, for shape "points"


Command = Union[Init, Step, Input, Close, SetFormation, AddAgent, RemoveAgent, Reshape]

# The one table of wire tags.
_TAGS: dict[type, str] = {
    Init: "init",
    Step: "step",
    Input: "input",
    Close: "close",
    SetFormation: "formation",
    AddAgent: "add",
    RemoveAgent: "remove",
    Reshape: "reshape",
}


def tag(cmd: Command) -> str:
    """The command's wire tag, which is also its `Outcome.kind`."""
    return _TAGS[type(cmd)]


def encode(cmd: Command) -> bytes:
    tag = _TAGS[type(cmd)]
    if isinstance(cmd, Init):
        body: list[Any] = [list(cmd.agents), wire.array_to_bytes(cmd.positions), wire.array_to_bytes(cmd.extra),
                           cmd.law]
    elif isinstance(cmd, Step):
        body = [cmd.frame, cmd.epoch, wire.array_to_bytes(cmd.inputs)]
    elif isinstance(cmd, Input):
        body = [cmd.frame, cmd.epoch, cmd.agent, wire.array_to_bytes(cmd.u)]
    elif isinstance(cmd, Close):
        body = [cmd.frame, cmd.epoch]
    elif isinstance(cmd, SetFormation):
        body = [list(cmd.agents)]
    elif isinstance(cmd, AddAgent):
        body = [cmd.agent, wire.array_to_bytes(cmd.position), cmd.in_formation]
    elif isinstance(cmd, Reshape):
        body = [cmd.shape, cmd.spacing, cmd.heading, wire.array_to_bytes(cmd.points)]
    else:
        body = [cmd.agent]
    return wire.pack([tag, *body])


# A command is a msgpack array, whose first byte is a fixarray (0x90-0x9f),
# array 16 (0xdc) or array 32 (0xdd) header.  Bytes that start otherwise are
# refused before msgpack raises over them: every node applies every entry,
# and raising (the unpacker's exception, then ours) cost 6 us of a node's
# ~25 us per entry when the entries were 100 bytes of noise (bench_commit).
_ARRAY_FIRST_BYTES = frozenset(range(0x90, 0xA0)) | {0xDC, 0xDD}


def decode(data: Any) -> Command:
    """The command in `data`; WireError (a ValueError) for anything malformed."""
    if isinstance(data, (bytes, bytearray)) and (not data or data[0] not in _ARRAY_FIRST_BYTES):
        raise WireError("not a formation command (expected [tag, ...])")
    msg = wire.unpack(data)
    if not isinstance(msg, list) or not msg or not isinstance(msg[0], str):
        raise WireError("not a formation command (expected [tag, ...])")
    tag, body = msg[0], msg[1:]
    decoder = _DECODERS.get(tag)
    if decoder is None:
        raise WireError(f"unknown command tag {tag[:32]!r}")
    arity = decoder.__code__.co_argcount
    least = arity - len(decoder.__defaults__ or ())  # fields added later default (old logs)
    if not least <= len(body) <= arity:
        expected = arity if least == arity else f"{least} to {arity}"
        raise WireError(f"{tag}: expected {expected} fields, got {len(body)}")
    return decoder(*body)


def check_int(value: Any, what: str) -> int:
    # bool is an int to Python, never to us.
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _MAX_ID:
        raise WireError(f"{what}: expected an integer in [0, 2^63), got {value!r:.40}")
    return value


def check_ids(value: Any, what: str) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise WireError(f"{what}: expected a list of agent ids")
    ids = tuple(check_int(v, what) for v in value)
    # Ascending and unique: the order is the rank order of the formation, and
    # one spelling per set keeps equal states equal byte for byte.
    if any(a >= b for a, b in zip(ids, ids[1:])):
        raise WireError(f"{what}: agent ids must be unique and ascending")
    return ids


def _decode_init(agents: Any, positions: Any, extra: Any = b"", law: Any = "") -> Init:
    ids = check_ids(agents, "init agents")
    if not ids:
        raise WireError("init: no agents")
    if not isinstance(extra, bytes) or len(extra) % (8 * len(ids)) or len(extra) // (8 * len(ids)) > 2:
        raise WireError("init extra: expected n×c float64 bytes, c at most 2")
    if not isinstance(law, str) or len(law) > 64:
        raise WireError("init law: expected a fingerprint string")
    width = len(extra) // (8 * len(ids))
    return Init(ids, wire.bytes_to_array(positions, (len(ids), 2), "init positions"),
                wire.bytes_to_array(extra, (len(ids), width), "init extra"), law)


def _decode_step(frame: Any, epoch: Any, inputs: Any) -> Step:
    if not isinstance(inputs, bytes) or len(inputs) % 16:
        raise WireError("step inputs: expected n×2 float64 bytes")
    u = wire.bytes_to_array(inputs, (len(inputs) // 16, 2), "step inputs")
    return Step(check_int(frame, "step frame"), check_int(epoch, "step epoch"), u)


def _decode_input(frame: Any, epoch: Any, agent: Any, u: Any) -> Input:
    return Input(
        check_int(frame, "input frame"),
        check_int(epoch, "input epoch"),
        check_int(agent, "input agent"),
        wire.bytes_to_array(u, (2,), "input u"),
    )


def _decode_close(frame: Any, epoch: Any) -> Close:
    return Close(check_int(frame, "close frame"), check_int(epoch, "close epoch"))


def _decode_formation(agents: Any) -> SetFormation:
    return SetFormation(check_ids(agents, "formation agents"))


def _decode_add(agent: Any, position: Any, in_formation: Any) -> AddAgent:
    if not isinstance(in_formation, bool):
        raise WireError("add: in_formation must be a boolean")
    return AddAgent(check_int(agent, "add agent"), wire.bytes_to_array(position, (2,), "add position"), in_formation)


def _decode_remove(agent: Any) -> RemoveAgent:
    return RemoveAgent(check_int(agent, "remove agent"))


def _decode_reshape(shape: Any, spacing: Any, heading: Any, points: Any) -> Reshape:
    if not isinstance(shape, str) or len(shape) > 32:
        raise WireError("reshape: shape must be a short string")
    for name, value in (("spacing", spacing), ("heading", heading)):
        if not isinstance(value, float):
            raise WireError(f"reshape: {name} must be a float")
    if not isinstance(points, bytes) or len(points) % 16:
        raise WireError("reshape points: expected m×2 float64 bytes")
    return Reshape(shape, spacing, heading, wire.bytes_to_array(points, (len(points) // 16, 2), "reshape points"))


_DECODERS = {
    "init": _decode_init,
    "step": _decode_step,
    "input": _decode_input,
    "close": _decode_close,
    "formation": _decode_formation,
    "add": _decode_add,
    "remove": _decode_remove,
    "reshape": _decode_reshape,
}
assert set(_DECODERS) == set(_TAGS.values())


# ---- helpers for the proposer side: they return the bytes to propose -------------


def _checked(cmd: Command) -> bytes:
    # Round-trip through the decoder so a proposer learns at once (WireError)
    # that it built something every node would refuse.
    data = encode(cmd)
    decode(data)
    return data


def draw_position(settings: FormationSettings, agent: int) -> np.ndarray:
    """Agent's initial position: uniform within ±spread of the centre.

    One generator per (seed, agent), so an agent's start does not depend on
    how many others there are, and a joining agent gets a fresh draw too.
    It is the standard library's (seeded by a string: the same draws on
    every platform), not numpy's: numpy.random cost the one node that draws
    -- the first leader -- 3 MiB of memory to draw two numbers per agent
    (issue 22: every seed's starts moved with the change).
    """
    rng = random.Random(f"{settings.seed}/{agent}")
    spread = settings.spread
    cx, cy = settings.center
    return np.array([cx + rng.uniform(-spread, spread), cy + rng.uniform(-spread, spread)], dtype=np.float64)


def initial_positions(settings: FormationSettings, agents: Iterable[int]) -> np.ndarray:
    """n×2 positions for `agents` in the order given."""
    rows = [draw_position(settings, a) for a in agents]
    return np.array(rows, dtype=np.float64).reshape(len(rows), 2)


def initial_extra(settings: FormationSettings, agents: Iterable[int]) -> np.ndarray:
    """n×c starting extra state of the settings' dynamics model for `agents` in the order given."""
    return model(settings.dynamics).initial(settings, [int(a) for a in agents])


def init_command(agents: Sequence[int], positions: np.ndarray | None = None,
                 settings: FormationSettings | None = None, law: str = "") -> bytes:
    """Init with the given positions (row i for agents[i]), or drawn from settings.seed,
    the model's starting extra state, and the law's fingerprint `law`."""
    agents = [int(a) for a in agents]
    settings = settings or FormationSettings()
    if positions is None:
        positions = initial_positions(settings, agents)
    positions = np.asarray(positions, dtype=np.float64)
    extra = initial_extra(settings, agents)
    order = sorted(range(len(agents)), key=agents.__getitem__)
    return _checked(Init(tuple(agents[i] for i in order), positions[order], extra[order], law))


def step_command(frame: int, epoch: int, inputs: np.ndarray) -> bytes:
    return _checked(Step(frame, epoch, np.asarray(inputs, dtype=np.float64)))


def input_command(frame: int, epoch: int, agent: int, u: Sequence[float]) -> bytes:
    return _checked(Input(frame, epoch, agent, np.asarray(u, dtype=np.float64)))


def close_command(frame: int, epoch: int) -> bytes:
    return _checked(Close(frame, epoch))


def formation_command(agents: Iterable[int]) -> bytes:
    return _checked(SetFormation(tuple(sorted(int(a) for a in agents))))


def add_agent_command(agent: int, position: Sequence[float], in_formation: bool = True) -> bytes:
    return _checked(AddAgent(agent, np.asarray(position, dtype=np.float64), bool(in_formation)))


def remove_agent_command(agent: int) -> bytes:
    return _checked(RemoveAgent(agent))


def reshape_command(shape: str, spacing: float = 1.0, heading: float = 0.0,
                    points: Sequence[Sequence[float]] = ()) -> bytes:
    """The formation takes `shape` (checked by every node when applied: a
    shape it cannot take is refused there)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return _checked(Reshape(str(shape), float(spacing), float(heading), pts))
