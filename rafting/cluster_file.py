"""The static cluster file: where every founding node listens, in the style
of etcd's `--initial-cluster`.

    # cluster.toml -- the same file on every host
    [nodes]
    0 = "10.0.0.1:4321"
    1 = "10.0.0.2:4321"
    2 = { address = "10.0.0.3:4321", data_dir = "/var/lib/rafting" }

    [cluster]            # optional: any settings table of rafting/settings.py
    fsync = "always"

`rafting-node --cluster FILE --id N` binds the address of node N only, and
dials the others at theirs.  The founding members are the file's nodes.  A
node not in the file joins (`--join`) and is given its own address
(`--address HOST:PORT`); the leader puts that address into the configuration
entry that adds it (Raft §6), so every member learns it from the log and no
file has to be edited when the cluster grows.

Errors name the file, the key and the reason; nothing is guessed.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from rafting.settings import SettingsError, read_toml

NODE_KEYS = {"address", "data_dir"}


class ClusterFileError(SettingsError):
    """A cluster file that cannot be read or makes no sense."""


@dataclass(frozen=True)
class NodeEntry:
    host: str
    port: int
    data_dir: str | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port

    def __str__(self) -> str:
        return format_address(self.address)


def format_address(addr: tuple[str, int]) -> str:
    host, port = addr
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_address(text: str, where: str = "address") -> tuple[str, int]:
    """"host:port" (or "[v6]:port") to (host, port); a clear error otherwise."""
    if not isinstance(text, str) or not text.strip():
        raise ClusterFileError(f"{where}: expected \"host:port\", got {text!r}")
    text = text.strip()
    if text.startswith("["):
        host, sep, port = text[1:].partition("]:")
    else:
        host, sep, port = text.rpartition(":")
        if ":" in host:
            raise ClusterFileError(f"{where}: an IPv6 address goes in brackets, as \"[{host}]:{port}\"")
    if not sep or not host:
        raise ClusterFileError(f"{where}: expected \"host:port\", got {text!r}")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ClusterFileError(f"{where}: port must be a number in 1..65535, got {port!r}")
    if host in ("0.0.0.0", "::"):
        raise ClusterFileError(f"{where}: {host} is not an address others can dial; name the host's own address")
    return host, int(port)


def parse(data: dict, where: str) -> dict[int, NodeEntry]:
    """The [nodes] table of an already-parsed TOML document."""
    if "nodes" not in data:
        raise ClusterFileError(f"{where}: no [nodes] table (each node as id = \"host:port\")")
    table = data["nodes"]
    if not isinstance(table, dict) or not table:
        raise ClusterFileError(f"{where}: [nodes] must be a table with at least one node")
    nodes: dict[int, NodeEntry] = {}
    seen: dict[tuple[str, int], int] = {}
    for key, value in table.items():
        at = f"{where} [nodes] {key}"
        if not key.isdigit():
            raise ClusterFileError(f"{at}: a node's key is its id, a non-negative integer")
        node = int(key)
        if node in nodes:
            raise ClusterFileError(f"{at}: node {node} is given twice")
        data_dir = None
        if isinstance(value, dict):
            unknown = set(value) - NODE_KEYS
            if unknown:
                raise ClusterFileError(f"{at}: unknown key(s) {sorted(unknown)}; known: {sorted(NODE_KEYS)}")
            if "address" not in value:
                raise ClusterFileError(f"{at}: missing key 'address'")
            data_dir = value.get("data_dir")
            if data_dir is not None and (not isinstance(data_dir, str) or not data_dir):
                raise ClusterFileError(f"{at} data_dir: expected a path, got {data_dir!r}")
            value = value["address"]
        host, port = parse_address(value, at)
        if (host, port) in seen:
            raise ClusterFileError(f"{at}: {host}:{port} is also node {seen[host, port]}'s address")
        seen[host, port] = node
        nodes[node] = NodeEntry(host, port, data_dir)
    return dict(sorted(nodes.items()))


def load(path: str | Path) -> dict[int, NodeEntry]:
    """The nodes of a cluster file, by id."""
    return parse(read_toml(path, ClusterFileError, "the cluster file"), str(path))


@lru_cache(maxsize=8)
def _cached(path: str, mtime_ns: int) -> dict[int, NodeEntry]:
    return load(path)


def nodes_of(path: str | Path) -> dict[int, NodeEntry]:
    """`load`, read again only when the file changes."""
    try:
        mtime = Path(path).stat().st_mtime_ns
    except OSError as exc:
        raise ClusterFileError(f"{path}: cannot read the cluster file: {exc.strerror or exc}") from None
    return _cached(str(path), mtime)


def dump(nodes: dict[int, tuple[str, int]]) -> dict[str, dict[str, str]]:
    """A [nodes] table for `settings.dump_toml`."""
    return {"nodes": {str(n): format_address(addr) for n, addr in sorted(nodes.items())}}


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
