"""Every setting of a run, defined once.

Five frozen dataclasses make up `Settings`, one per concern and one TOML
table each:

    [cluster]    ClusterSettings    processes, ports, disks (below)
    [raft]       RaftTable          the Raft core's `RaftSettings`, its tick
                                    counts given in milliseconds (below)
    [net]        NetSettings        the transport (rafting/net/settings.py)
    [links]      LinkSettings       radio-like links: delay, jitter, loss, range,
                                    and [[links.pair]] overrides (rafting/net/link_model.py)
    [formation]  FormationSettings  the swarm (rafting/formation/settings.py)

The same definitions feed the command-line options of `rafting-node` and
`rafting-cluster up` (rafting/options.py: each field's docstring is its help,
its `unit` metadata its unit), the tables of scenario files and of a run's
`cluster.toml`, and the nodes themselves.  `RaftTable` is made from the
fields of `RaftSettings` (rafting/raft/settings.py), so a core setting is
reachable everywhere the day it is added; `RaftTable.in_ticks` is the one
place milliseconds become ticks.  Unknown keys and wrong types are refused
with the file, the table, the key and the reason.

Files written before [raft] existed keep reading as they did: their
`[timing]` table and `[cluster]` `snapshot_entries` / `max_entry_bytes` are
[raft] keys now, under the same names.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import tomllib
import typing
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from rafting.formation import FormationSettings
from rafting.net.link_model import LinkSettings
from rafting.net.settings import NetSettings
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
    voters: int = 0
    """Raft voters among the agents (odd); the others are Raft learners that
    apply the whole log. 0: every agent up to 5, then 5."""
    cluster_file: str = field(default="", metadata={"aliases": ("--cluster",)})  # etcd's spelling: --cluster FILE --id N
    """A static cluster file ([nodes] id = "host:port", see docs/deploy.md); its addresses replace host and base_port."""
    netns: bool = field(default=False, metadata={"only": "rafting-cluster"})
    """Each agent in a network namespace of its own, joined by veth links (root only; see cluster/supervisor/netns.py)."""
    web: int = field(default=0, metadata={"only": "rafting-cluster", "const": 8321, "unit": "port"})
    """Serve the live web view from the supervisor on 127.0.0.1:PORT (`--web` alone: 8321; 0: no view;
    see cluster/web/)."""

    def validate(self) -> None:
        if self.agents < 1:
            raise SettingsError(f"agents must be at least 1, got {self.agents}")
        if not 0 < self.base_port < 65536 or self.base_port + self.agents > 65536:
            raise SettingsError(f"base_port {self.base_port} leaves no room for {self.agents} agents")
        if self.fsync not in ("always", "never"):
            raise SettingsError(f'fsync must be "always" or "never", got {self.fsync!r}')
        if self.frames < 0:
            raise SettingsError(f"frames must be >= 0, got {self.frames}")
        if not 0 <= self.web < 65536:
            raise SettingsError(f"web must be a port (1..65535) or 0 for no web view, got {self.web}")
        if self.voters < 0 or self.voters > self.agents:
            raise SettingsError(f"voters must be 0 (the default) or 1..agents ({self.agents}), got {self.voters}")
        if self.voters and self.voters % 2 == 0:
            # An even voting set tolerates no more failures than the odd one below it
            # and needs a larger quorum (thesis §4: majorities of the voters).
            raise SettingsError(f"voters must be odd, got {self.voters}")

    def voting_set(self) -> int:
        """How many voters the cluster keeps.  The default is every agent up
        to 5: with 2 or 4 agents that is an even set, kept so because every
        agent of a small swarm voted before learners existed."""
        return self.voters or min(self.agents, 5)


# --- [raft]: the core's settings, in milliseconds ------------------------------------------

TICK_MS = 10.0
"""The default tick: RaftSettings' default tick counts are the design's
figures at this tick (a 50 ms heartbeat, 150-300 ms elections)."""


def _raft_table(core: type = RaftSettings) -> type:
    """`RaftTable`: `tick_ms`, then the fields of `core` in order, each
    `*_ticks*` field in milliseconds instead (heartbeat_ticks -> heartbeat_ms,
    election_ticks_min -> election_min_ms), with the core's defaults (at
    TICK_MS) and docstrings."""
    docs, hints = field_docs(core), typing.get_type_hints(core)
    specs: list[tuple[str, Any, Any]] = [("tick_ms", float, field(default=TICK_MS, metadata={
        "unit": "ms", "help": "One tick of the Raft core; the other *_ms settings are rounded to whole ticks."}))]
    for f in fields(core):
        meta = {"help": docs.get(f.name, "")}
        if "_ticks" in f.name:
            name = f.name.replace("_ticks", "") + "_ms"
            specs.append((name, float, field(default=f.default * TICK_MS, metadata=meta | {"unit": "ms", "ticks": f.name})))
        else:
            unit = {"unit": "bytes"} if f.name.endswith("_bytes") else {}
            specs.append((f.name, hints[f.name], field(default=f.default, metadata=meta | unit)))
    cls = dataclasses.make_dataclass("RaftTable", specs, frozen=True,
                                     namespace={"in_ticks": _in_ticks, "validate": _validate_raft})
    cls.__module__ = __name__
    cls.__doc__ = ("The [raft] table: the Raft core's RaftSettings with its tick counts in milliseconds "
                   "(`in_ticks` makes the core's settings).")
    return cls


def _in_ticks(self) -> RaftSettings:
    """The core's settings: each millisecond field rounded to whole ticks of
    `tick_ms` (at least one) -- the one place milliseconds become ticks."""
    values = {}
    for f in fields(self):
        if f.name != "tick_ms":
            ticks = f.metadata.get("ticks")
            value = getattr(self, f.name)
            values[ticks or f.name] = max(1, round(value / self.tick_ms)) if ticks else value
    try:
        return RaftSettings(**values)
    except ValueError as exc:
        given = ", ".join(f"{f.name} {getattr(self, f.name):g}" for f in fields(self) if "ticks" in f.metadata)
        raise SettingsError(f"[raft] {exc} (ticks of tick_ms {self.tick_ms:g}, from {given})") from None


def _validate_raft(self) -> None:
    durations = [f.name for f in fields(self) if f.metadata.get("unit") == "ms"]
    for name in durations:
        if not getattr(self, name) > 0:
            raise SettingsError(f"[raft] {name} must be > 0 milliseconds, got {getattr(self, name)}")
    for name in ("snapshot_entries", "max_bytes_per_message", "snapshot_log_bytes"):
        if getattr(self, name) < 1:
            raise SettingsError(f"[raft] {name} must be >= 1, got {getattr(self, name)}")
    self.in_ticks()


# --- the whole ----------------------------------------------------------------------------


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (its help text).  Read
    from the source once per class: parsing it was two thirds of a node's
    start-up CPU (the zygote reads them once for all the nodes it forks)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    docs, body = {}, tree.body[0].body
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


RaftTable = _raft_table()


@dataclass(frozen=True)
class Settings:
    cluster: ClusterSettings = ClusterSettings()
    raft: RaftTable = RaftTable()  # type: ignore[valid-type]  # made from RaftSettings' fields
    net: NetSettings = NetSettings()
    links: LinkSettings = LinkSettings()
    formation: FormationSettings = FormationSettings()

    def validate(self) -> "Settings":
        self.cluster.validate()
        self.raft.validate()
        self._fits_a_frame()
        try:
            self.formation.validate(self.cluster.agents)
        except ValueError as exc:
            raise SettingsError(f"formation: {exc}") from None
        return self

    def _fits_a_frame(self) -> None:
        # An AppendEntries carrying the largest batch must fit a frame at any index.
        core, frame = self.raft.in_ticks(), self.net.max_frame_size
        worst = max_append_entries_size(core.max_entries_per_message, core.max_message_data)
        if worst > frame:
            limit = frame - max_append_entries_size(core.max_entries_per_message, 0)
            raise SettingsError(
                f"max_entry_bytes must be in [1, {limit}] (and max_bytes_per_message at most that) for an "
                f"AppendEntries of {core.max_entries_per_message} entries to fit [net] max_frame_size {frame}, got "
                f"max_entry_bytes {core.max_entry_bytes}, max_bytes_per_message {core.max_bytes_per_message}")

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
        return cls.from_dict({k: v for k, v in data.items() if k in SETTINGS_TABLES}, str(path))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "settings") -> "Settings":
        unknown = set(data) - set(SETTINGS_TABLES)
        if unknown:
            raise SettingsError(f"{where}: unknown table(s) {sorted(unknown)}; known: {sorted(PARTS)}")
        for name, table in data.items():
            if not isinstance(table, Mapping):
                raise SettingsError(f"{where}: [{name}] must be a table")
        data = _moved_to_raft(data, where)
        return cls(**{name: build(part, data.get(name, {}), f"{where} [{name}]") for name, part in PARTS.items()})


PARTS: dict[str, type] = typing.get_type_hints(Settings)
"""Each table's name and dataclass, in the order files are written."""

MOVED = {"timing": ("tick_ms", "heartbeat_ms", "election_min_ms", "election_max_ms"),
         "cluster": ("snapshot_entries", "max_entry_bytes")}
"""Keys that older files hold outside [raft], by table."""

SETTINGS_TABLES = (*PARTS, "timing")
"""The tables of a file that are settings (the older files' [timing] too)."""


def _moved_to_raft(data: Mapping[str, Any], where: str) -> dict[str, Any]:
    """`data` with the keys of MOVED taken into [raft] (given twice: refused)."""
    out = {name: dict(table) for name, table in data.items()}
    raft = out.setdefault("raft", {})
    for old, keys in MOVED.items():
        table = out.get(old, {})
        for key in keys:
            if key in table:
                if key in raft:
                    raise SettingsError(f"{where}: {key} is given in both [{old}] and [raft]; it belongs in [raft]")
                raft[key] = table.pop(key)
    timing = out.pop("timing", {})
    if timing:
        raise SettingsError(f"{where} [timing]: unknown key(s) {sorted(timing)}; known: {sorted(MOVED['timing'])}")
    return out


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
    """TOML for tables of scalars and flat lists, and lists of such tables
    (`[[links.pair]]`): all our settings need."""
    out = []
    for name, table in tables.items():
        out.append(f"[{name}]")
        arrays = {}
        for key, value in table.items():
            if isinstance(value, (list, tuple)) and value and all(isinstance(v, Mapping) for v in value):
                arrays[key] = value
            elif not (isinstance(value, (list, tuple)) and not value and key in _TABLE_ARRAYS.get(name, ())):
                out.append(f"{key} = {_toml_value(value)}")
        out.append("")
        for key, entries in arrays.items():
            for entry in entries:
                out.append(f"[[{name}.{key}]]")
                out.extend(f"{k} = {_toml_value(v)}" for k, v in entry.items())
                out.append("")
    return "\n".join(out)


_TABLE_ARRAYS = {"links": ("pair",)}
"""Keys that hold a list of tables: an empty one is written as nothing at all."""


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


def field_types(cls) -> dict[str, Any]:
    """Each field's type, resolved (the modules use `from __future__ import annotations`)."""
    return typing.get_type_hints(cls)


def _table(obj) -> dict[str, Any]:
    out = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, tuple) and value and hasattr(value[0], "to_table"):
            value = [v.to_table() for v in value]  # a list of tables ([[links.pair]])
        out[f.name] = [list(v) if isinstance(v, tuple) else v for v in value] if isinstance(value, tuple) else value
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
    elif typing.get_origin(kind) is tuple and typing.get_args(kind)[-1:] == (Ellipsis,) \
            and hasattr(typing.get_args(kind)[0], "from_table"):
        item = typing.get_args(kind)[0]  # a list of tables, each read by its class ([[links.pair]])
        if isinstance(value, (list, tuple)):
            try:
                return tuple(v if isinstance(v, item) else item.from_table(v, f"{key}[{i}]")
                             for i, v in enumerate(value))
            except ValueError as exc:
                raise SettingsError(str(exc)) from None
    elif typing.get_origin(kind) is tuple and typing.get_args(kind)[-1:] == (Ellipsis,):
        item = typing.get_args(kind)[0]  # a list of any length, e.g. points = [[x, y], ...]
        if isinstance(value, (list, tuple)):
            return tuple(coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value))
    elif typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if isinstance(value, (list, tuple)) and len(value) == len(args):
            return tuple(coerce(v, a, key) for v, a in zip(value, args))
    raise SettingsError(f"{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")


def build(cls, table: Mapping[str, Any], where: str, base: Any = None):
    """An instance of `cls` from a table of (unchecked) values, over `base`
    (default: the defaults); every error names `where` and the key."""
    types = field_types(cls)
    unknown = set(table) - set(types)
    if unknown:
        raise SettingsError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(types)}")
    values = {key: coerce(value, types[key], f"{where} {key}") for key, value in table.items()}
    try:
        return dataclasses.replace(base, **values) if base is not None else cls(**values)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"{where}: {exc}") from None
