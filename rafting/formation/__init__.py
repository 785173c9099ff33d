"""Formation control: the laws (built-in and a user's), the shapes, the
dynamics models and the replicated swarm state.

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
from rafting.formation.commands import reshape_command
from rafting.formation.polygon import vertices
from rafting.formation.settings import FormationSettings
from rafting.formation.outcome import Outcome
from rafting.formation.swarm import SnapshotError, Swarm
from rafting.formation.user_law import LawError, LawMismatch
from rafting.formation.wire import WireError

__all__ = [
    "FormationSettings",
    "LawError",
    "LawMismatch",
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
    "reshape_command",
    "step_command",
    "vertices",
]
