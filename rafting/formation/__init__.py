"""Formation control: the laws, the polygon goals and the replicated integrator.

`Swarm` is the state machine every node feeds with committed entries; the
`*_command` helpers build those entries; `reference.integrate` is the
independent simulation that fault-free runs must equal bit for bit.
"""

from rafting.formation.commands import (
    add_agent_command,
    close_command,
    decode,
    draw_position,
    formation_command,
    init_command,
    initial_positions,
    input_command,
    remove_agent_command,
    step_command,
)
from rafting.formation.polygon import vertices
from rafting.formation.settings import FormationSettings
from rafting.formation.swarm import Outcome, SnapshotError, Swarm
from rafting.formation.wire import WireError

__all__ = [
    "FormationSettings",
    "Outcome",
    "SnapshotError",
    "Swarm",
    "WireError",
    "add_agent_command",
    "close_command",
    "decode",
    "draw_position",
    "formation_command",
    "init_command",
    "initial_positions",
    "input_command",
    "remove_agent_command",
    "step_command",
    "vertices",
]
