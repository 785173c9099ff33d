"""What a node's command line and settings file say about Raft and the
network is what its core and its transport run with (rafting/settings.py,
`RaftTable.in_ticks`: milliseconds become ticks in one place)."""

from __future__ import annotations

from rafting import node_cli
from rafting.agent.node import AgentNode


def test_a_heartbeat_and_net_settings_given_to_rafting_node_reach_the_raft_core_and_transport(tmp_path):
    config = tmp_path / "cluster.toml"
    config.write_text("[raft]\ntick_ms = 5.0\nmax_inflight = 3\n[net]\nqueue_messages = 9\n")
    args = node_cli.build_parser().parse_args(
        ["--id", "0", "--agents", "1", "--config", str(config), "--heartbeat-ms", "20", "--election-min-ms", "100",
         "--election-max-ms", "200", "--handshake-timeout", "0.75"])
    node = AgentNode.open(0, node_cli.load_settings(args), tmp_path / "node", "token", founders={}, join=False,
                          started=0.0, stop=lambda code: None)
    try:
        core = node.raft.settings
        assert (core.heartbeat_ticks, core.election_ticks_min, core.election_ticks_max, core.max_inflight) == \
            (4, 20, 40, 3)
        assert node.net.config.queue_messages == 9 and node.net.config.handshake_timeout == 0.75
    finally:
        node.storage.close()
        node.machine.close()
        node.telemetry.close()
