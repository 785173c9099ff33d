"""What a node's command line and settings file say about Raft and the
network is what its core and its transport run with (rafting/settings.py,
`RaftTable.in_ticks`: milliseconds become ticks in one place)."""

from __future__ import annotations



def test_a_heartbeat_and_net_settings_given_to_rafting_node_reach_the_raft_core_and_transport(tmp_path, open_agent):
    config = tmp_path / "cluster.toml"
    config.write_text("[raft]\ntick_ms = 5.0\nmax_inflight = 3\n[net]\nqueue_messages = 9\n")
    node = open_agent(0, "--agents", "1", "--config", str(config), "--heartbeat-ms", "20", "--election-min-ms",
                      "100", "--election-max-ms", "200", "--handshake-timeout", "0.75")
    core = node.raft.settings
    assert (core.heartbeat_ticks, core.election_ticks_min, core.election_ticks_max, core.max_inflight) == \
        (4, 20, 40, 3)
    assert node.net.config.queue_messages == 9 and node.net.config.handshake_timeout == 0.75
