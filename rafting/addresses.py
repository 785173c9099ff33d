"""Where each node listens, resolved once and handed to whoever needs it
(as hashicorp/raft's ServerAddressProvider is): the explicit entries -- a
cluster file's [nodes], or --peers -- and, for an id they do not name,
host:base_port+id.  Building an `AddressBook` is the only I/O (reading the
cluster file); looking an address up never reads anything.

A node's view of the live configuration (a node that joined from another
host) is its own: rafting/agent/peers.py asks the book only for ids the
configuration does not place.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping

from rafting import cluster_file
from rafting.settings import Settings

Address = tuple[str, int]


class AddressBook:
    def __init__(self, host: str, base_port: int, entries: Mapping[int, Address] | None = None) -> None:
        self.host = host
        self.base_port = base_port
        self.entries: dict[int, Address] = dict(entries or {})

    @classmethod
    def of(cls, settings: Settings, entries: Mapping[int, Address] | None = None) -> AddressBook:
        """The book the settings describe (their cluster file read now, if
        they name one), with `entries` (e.g. --peers) over it."""
        book = cls(settings.cluster.host, settings.cluster.base_port)
        if settings.cluster.cluster_file:
            book.entries = {n: e.address for n, e in cluster_file.nodes_of(settings.cluster.cluster_file).items()}
        book.entries |= dict(entries or {})
        return book

    def address(self, node_id: int) -> Address:
        return self.entries.get(node_id) or (self.host, self.base_port + node_id)

    def __repr__(self) -> str:
        return f"AddressBook({self.host}:{self.base_port}+id, {len(self.entries)} entries)"


def parse_peers(text: str) -> dict[int, Address]:
    """`--peers 0=HOST:PORT,1=HOST:PORT` (an argparse type: a bad item is its error)."""
    peers = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        try:
            node, addr = item.split("=", 1)
            host, port = addr.rsplit(":", 1)
            peers[int(node)] = (host, int(port))
        except ValueError:
            raise argparse.ArgumentTypeError(f"peer {item!r} is not ID=HOST:PORT") from None
    return peers
