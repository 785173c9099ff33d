"""One way to open an agent node in a test: as `rafting-node` would, from
its command-line options, never listening, and closed at teardown."""

import asyncio

import pytest

from rafting import node_cli
from rafting.agent.build import open_node
from rafting.agent.node import AgentNode


@pytest.fixture
def open_agent(tmp_path):
    """open_agent(node_id, *options, data=None, **kwargs) -> AgentNode:
    `options` are rafting-node's (`--agents 3`, ...), `data` its directory
    (default tmp_path/<id>), `kwargs` more of open_node's (rafting/agent/build.py)."""
    nodes: list[AgentNode] = []

    def open_(node_id: int, *options: str, data=None, **kwargs) -> AgentNode:
        args = node_cli.build_parser().parse_args(["--id", str(node_id), *options])
        node = open_node(node_id, node_cli.load_settings(args), data or tmp_path / str(node_id), "token",
                              founders={}, join=False, started=0.0, stop=lambda code: None, **kwargs)
        nodes.append(node)
        return node

    yield open_
    for node in nodes:
        asyncio.run(node.close())
