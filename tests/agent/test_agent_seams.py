"""AgentNode builds neither its storage nor its transport (rafting/agent/
node.py): it is handed both, as hashicorp/raft's NewRaft is handed its
stores and transport; rafting/agent/build.py builds them for a real node,
and leaves nothing open when the node cannot be wired."""

from __future__ import annotations

import asyncio

import pytest

from rafting import node_cli
from rafting.addresses import AddressBook
from rafting.agent.build import open_node, open_storage, tcp_transport
from rafting.agent.node import AgentNode
from rafting.records import RecordError


def _settings(*options: str):
    return node_cli.load_settings(node_cli.build_parser().parse_args(["--id", "1", *options]))


def test_a_node_uses_the_storage_and_the_transport_it_is_handed(tmp_path):
    settings = _settings("--agents", "3")
    storage = open_storage(tmp_path / "1", settings)
    asked = []

    def maker(listen, peers, **handlers):
        asked.append((listen, peers, sorted(handlers)))
        return tcp_transport(1, settings, "token")(listen, peers, **handlers)

    node = AgentNode(1, settings, tmp_path / "1", "token", storage, maker, founders={}, join=False, started=0.0,
                     stop=lambda *a: None)
    try:
        assert node.storage is storage and node.driver.storage is storage
        assert len(asked) == 1, "the transport is made once"
        listen, peers, handlers = asked[0]
        book = AddressBook.of(settings)
        assert listen == book.address(1)
        assert peers == {0: book.address(0), 2: book.address(2)}
        assert handlers == ["links", "on_admin", "on_message", "on_peer_down"]  # (and its link model, issue 21)
        assert node.net.listen == listen and node.net.token == b"token" and node.net.link_model is node.radio.model
    finally:
        asyncio.run(node.close())
    open_storage(tmp_path / "1", settings).close()  # closing the node released its storage's lock


def test_a_node_that_cannot_be_wired_leaves_its_storage_free_to_open_again(tmp_path):
    settings = _settings("--agents", "3")
    (tmp_path / "1" / "applied.csv").mkdir(parents=True)  # a record file it cannot open
    with pytest.raises((RecordError, OSError)):
        open_node(1, settings, tmp_path / "1", "token", founders={}, join=False, started=0.0, stop=lambda *a: None)
    open_storage(tmp_path / "1", settings).close()  # the lock was released
