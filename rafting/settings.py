"""Every setting of a run, defined once.

Three frozen dataclasses -- `ClusterSettings` (processes, ports, disks),
`TimingSettings` (Raft's clocks, in milliseconds) and the formation's own
`FormationSettings` -- make up `Settings`.  The same definitions feed the
command-line options of `rafting-node` and `rafting-cluster` (their help is
the field's docstring), the `[cluster]`, `[timing]` and `[formation]` tables
of scenario files and of a run's `cluster.toml`, and the nodes themselves.
Unknown keys and wrong types are refused with the key and the reason.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import tomllib
import typing
from dataclasses import dataclass, fields
from typing import Any, Mapping

from rafting.formation import FormationSettings
from rafting.net.framing import DEFAULT_MAX_FRAME_SIZE
from rafting.raft import RaftSettings
from rafting.raft_wire import max_append_entries_size


class SettingsError(ValueError):
    """A setting with a wrong name, type or value."""


@dataclass(frozen=True)
class ClusterSettings:
    agents: int = 5
    """Number of agents (one Raft node process each) the cluster starts with."""
    host: str = "127.0.0.1"
    """Address the nodes listen on (loopback unless you mean it)."""
    base_port: int = 4321
    """Node i listens on base_port + i."""
    cluster_id: str = "rafting"
    """Name of the cluster, checked in every handshake."""
    fsync: str = "always"
    """"always": fsync before answering (group commit); "never": leave it to the OS."""
    frames: int = 0
    """Stop after this many frames (0: run until stopped)."""
    leave_on_failure: bool = False
    """When the leader finds an agent unresponsive, take it out of the formation."""
    snapshot_entries: int = 2000
    """Snapshot the state machine after this many applied entries."""
    voters: int = 0
    """Raft voters among the agents (odd); the others are Raft learners that
    apply the whole log. 0: every agent up to 5, then 5."""
    max_entry_bytes: int = RaftSettings.max_entry_bytes
    """The largest command a node takes (bytes); larger proposals are refused."""
    cluster_file: str = ""
    """A static cluster file ([nodes] id = "host:port", see docs/deploy.md); its addresses replace host and base_port."""
    netns: bool = False
    """Each agent in a network namespace of its own, joined by veth links (root only; see cluster/netns.py)."""

    def validate(self) -> None:
        if self.agents < 1:
            raise SettingsError(f"agents must be at least 1, got {self.agents}")
        if not 0 < self.base_port < 65536 or self.base_port + self.agents > 65536:
            raise SettingsError(f"base_port {self.base_port} leaves no room for {self.agents} agents")
        if self.fsync not in ("always", "never"):
            raise SettingsError(f'fsync must be "always" or "never", got {self.fsync!r}')
        if self.frames < 0 or self.snapshot_entries < 1:
            raise SettingsError("frames must be >= 0 and snapshot_entries >= 1")
        if self.voters < 0 or self.voters > self.agents:
            raise SettingsError(f"voters must be 0 (the default) or 1..agents ({self.agents}), got {self.voters}")
        if self.voters and self.voters % 2 == 0:
            # An even voting set tolerates no more failures than the odd one below it
            # and needs a larger quorum (thesis §4: majorities of the voters).
            raise SettingsError(f"voters must be odd, got {self.voters}")
        # An AppendEntries carrying the largest entry must fit a frame at any index.
        raft = RaftSettings(max_entry_bytes=max(1, self.max_entry_bytes))
        worst = max_append_entries_size(raft.max_entries_per_message, raft.max_message_data)
        if self.max_entry_bytes < 1 or worst > DEFAULT_MAX_FRAME_SIZE:
            raise SettingsError(f"max_entry_bytes must be in [1, {self.max_entry_limit()}], got {self.max_entry_bytes}")

    def voting_set(self) -> int:
        """How many voters the cluster keeps.  The default is every agent up
        to 5: with 2 or 4 agents that is an even set, kept so because every
        agent of a small swarm voted before learners existed."""
        return self.voters or min(self.agents, 5)

    @staticmethod
    def max_entry_limit() -> int:
        raft = RaftSettings()
        return DEFAULT_MAX_FRAME_SIZE - max_append_entries_size(raft.max_entries_per_message, 0)


@dataclass(frozen=True)
class TimingSettings:
    tick_ms: float = 10.0
    """One tick of the Raft core, in milliseconds."""
    heartbeat_ms: float = 50.0
    """Leader heartbeat interval."""
    election_min_ms: float = 150.0
    """Lower end of the randomized election timeout."""
    election_max_ms: float = 300.0
    """Upper end of the randomized election timeout."""

    def raft(self, snapshot_entries: int = RaftSettings.snapshot_entries,
             max_entry_bytes: int = RaftSettings.max_entry_bytes) -> RaftSettings:
        ticks = lambda ms: max(1, round(ms / self.tick_ms))  # noqa: E731
        try:
            return RaftSettings(
                heartbeat_ticks=ticks(self.heartbeat_ms),
                election_ticks_min=ticks(self.election_min_ms),
                election_ticks_max=ticks(self.election_max_ms),
                snapshot_entries=snapshot_entries,
                max_entry_bytes=max_entry_bytes,
            )
        except ValueError as exc:
            raise SettingsError(f"timing: {exc}") from None

    def validate(self) -> None:
        if not self.tick_ms > 0:
            raise SettingsError(f"tick_ms must be positive, got {self.tick_ms}")
        self.raft()


@dataclass(frozen=True)
class Settings:
    cluster: ClusterSettings = ClusterSettings()
    timing: TimingSettings = TimingSettings()
    formation: FormationSettings = FormationSettings()

    def validate(self) -> "Settings":
        self.cluster.validate()
        self.timing.validate()
        try:
            self.formation.validate(self.cluster.agents)
        except ValueError as exc:
            raise SettingsError(f"formation: {exc}") from None
        return self

    def raft(self) -> RaftSettings:
        return self.timing.raft(self.cluster.snapshot_entries, self.cluster.max_entry_bytes)

    def address(self, node_id: int) -> tuple[str, int]:
        """Where node `node_id` listens: its entry in the cluster file, if
        there is one, else host:base_port+id."""
        if self.cluster.cluster_file:
            from rafting.cluster_file import nodes_of

            entry = nodes_of(self.cluster.cluster_file).get(node_id)
            if entry is not None:
                return entry.address
        return self.cluster.host, self.cluster.base_port + node_id

    # --- TOML ------------------------------------------------------------------

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {f.name: _table(getattr(self, f.name)) for f in fields(self)}

    def to_toml(self) -> str:
        return dump_toml(self.to_dict())

    @classmethod
    def from_file(cls, path) -> "Settings":
        """The settings tables of a TOML file (a run's cluster.toml also holds
        other tables, e.g. [scenario], which are not settings)."""
        data = read_toml(path, SettingsError)
        return cls.from_dict({k: v for k, v in data.items() if k in PARTS}, str(path))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "settings") -> "Settings":
        parts = {}
        for name, part in PARTS.items():
            table = data.get(name, {})
            if not isinstance(table, Mapping):
                raise SettingsError(f"{where}: [{name}] must be a table")
            parts[name] = build(part, table, f"{where} [{name}]")
        unknown = set(data) - set(PARTS)
        if unknown:
            raise SettingsError(f"{where}: unknown table(s) {sorted(unknown)}")
        return cls(**parts)


PARTS = {"cluster": ClusterSettings, "timing": TimingSettings, "formation": FormationSettings}


def read_toml(path, error: type[Exception] | None = None, what: str = "the file") -> dict[str, Any]:
    """A TOML file's tables; an unreadable or invalid file raises `error`
    (SettingsError by default) naming the file, `what` it is and the reason."""
    error = error or SettingsError
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not TOML: {what} is not valid TOML ({exc})") from None


def dump_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """TOML for tables of scalars and flat lists (all our settings need)."""
    out = []
    for name, table in tables.items():
        out.append(f"[{name}]")
        for key, value in table.items():
            out.append(f"{key} = {_toml_value(value)}")
        out.append("")
    return "\n".join(out)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _types(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _table(obj) -> dict[str, Any]:
    out = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def coerce(value: Any, kind: Any, key: str) -> Any:
    """Check (and gently convert) one value against its field's type."""
    if kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    elif kind is str:
        if isinstance(value, str):
            return value
    elif typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if isinstance(value, (list, tuple)) and len(value) == len(args):
            return tuple(coerce(v, a, key) for v, a in zip(value, args))
    raise SettingsError(f"{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")


def build(cls, table: Mapping[str, Any], where: str):
    types = _types(cls)
    unknown = set(table) - set(types)
    if unknown:
        raise SettingsError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(types)}")
    values = {key: coerce(value, types[key], f"{where} {key}") for key, value in table.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"{where}: {exc}") from None


# --- command-line options ----------------------------------------------------------


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (its help text)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    docs, body = {}, tree.body[0].body
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


ALIASES = {"cluster_file": ("--cluster",)}  # etcd users' spelling: rafting-node --cluster FILE --id N


def add_options(parser: argparse.ArgumentParser, only: Mapping[str, set[str]] | None = None) -> None:
    """Add `--field-name` options for the fields of every part of Settings
    (or only those named in `only`, by part).  Unset options stay None."""
    for name, cls in PARTS.items():
        docs = field_docs(cls)
        group = parser.add_argument_group(f"{name} settings")
        for f in fields(cls):
            if only is not None and f.name not in only.get(name, set()):
                continue
            flags = ["--" + f.name.replace("_", "-"), *ALIASES.get(f.name, ())]
            kind = _types(cls)[f.name]
            help_text = f"{docs.get(f.name, '')} (default: {_default(f)})"
            if kind is bool:
                group.add_argument(*flags, dest=f"{name}.{f.name}", action=argparse.BooleanOptionalAction,
                                   default=None, help=help_text)
            elif typing.get_origin(kind) is tuple:
                group.add_argument(*flags, dest=f"{name}.{f.name}", type=float, nargs=len(typing.get_args(kind)),
                                   default=None, help=help_text, metavar="V")
            else:
                group.add_argument(*flags, dest=f"{name}.{f.name}", type=kind, default=None, help=help_text)


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def from_options(args: argparse.Namespace, base: Settings = Settings()) -> Settings:
    """`base` with every option the user gave laid over it."""
    parts = {}
    for name in PARTS:
        current = getattr(base, name)
        changes = {}
        for f in fields(current):
            value = getattr(args, f"{name}.{f.name}", None)
            if value is not None:
                changes[f.name] = tuple(value) if isinstance(value, list) else value
        parts[name] = dataclasses.replace(current, **changes) if changes else current
    return Settings(**parts)
