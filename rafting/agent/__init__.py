"""One agent process, in rooms of its own:

    process.py    the process's life: start, signals, background tasks, exit codes
    node.py       the wiring: the Raft core, its disk, its sockets, the rooms below;
                  the loop that feeds the core messages and ticks
    build.py      what a real node is handed: its storage on disk, its TCP transport
    peers.py      whom the node talks to, where they are, and the wire (encoding)
    machine.py    the state machine: committed entries into the Swarm, applied.csv, positions.csv
    frames.py     frame pacing: the leader proposes each frame when it is due
    inputs.py     input forwarding: under agent control, an agent's own input to the leader
    admin.py      the admin operations (status, transfer, membership, propose, ...)
    telemetry.py  what the node tells of itself: events.csv, status, latencies

The Ready contract itself is carried out by rafting/driver.py, the same
driver the test harnesses use.
"""

from rafting.agent.process import EXIT_INTERNAL_ERROR, EXIT_NET, EXIT_STORAGE, EXIT_STORAGE_FAILED, Agent

__all__ = ["EXIT_INTERNAL_ERROR", "EXIT_NET", "EXIT_STORAGE", "EXIT_STORAGE_FAILED", "Agent"]
