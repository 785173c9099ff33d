"""What a real node is handed: its storage on disk and its TCP transport.

`AgentNode` (node.py) builds neither; `open_node` builds both for it, the
way the process entry (process.py) and the in-process test cluster
(cluster/testbed/inprocess.py) both want them -- the same disk, the same
sockets -- and releases the storage again if the node cannot be wired.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from rafting.agent.node import AgentNode, TransportMaker
from rafting.agent.peers import Address
from rafting.net import Transport as NetTransport
from rafting.net.link_model import LinkModel
from rafting.settings import Settings
from rafting.storage import DiskStorage


def open_storage(data_dir: Path, settings: Settings) -> DiskStorage:
    """The node's log, hard state and snapshots in `data_dir`/raft, opened
    and recovered.  Raises StorageError if the disk cannot be opened."""
    data_dir.mkdir(parents=True, exist_ok=True)
    return DiskStorage.open(data_dir / "raft", fsync=settings.cluster.fsync)


def tcp_transport(node_id: int, settings: Settings, token: str) -> TransportMaker:
    """Node `node_id`'s TCP transport (rafting/net/transport.py), made when
    the node says where to listen and whom to reach."""
    def make(listen: Address, peers: dict[int, Address], *, on_message: Callable[[int, bytes], None],
             on_admin: Callable[[dict[str, Any]], dict[str, Any] | Awaitable[dict[str, Any]]],
             on_peer_down: Callable[[int], None], links: LinkModel | None = None) -> NetTransport:
        return NetTransport(node_id, listen, peers, settings.cluster.cluster_id, token, on_message=on_message,
                            on_admin=on_admin, on_peer_down=on_peer_down, config=settings.net, links=links)
    return make


def open_node(node_id: int, settings: Settings, data_dir: Path, token: str, founders: dict[int, Address],
              join: bool, started: float, stop: Callable[..., None], *, owns_process: bool = False) -> AgentNode:
    """A node on its own disk in `data_dir` and on TCP, not listening yet.
    Raises StorageError if the disk cannot be opened, RecordError if its
    record files cannot be written (a full disk); either way nothing is
    left open."""
    storage = open_storage(data_dir, settings)
    try:
        return AgentNode(node_id, settings, data_dir, token, storage, tcp_transport(node_id, settings, token),
                         founders, join, started, stop, owns_process=owns_process)
    except BaseException:
        storage.close()  # its lock, for whoever opens the directory next
        raise
