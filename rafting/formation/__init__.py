"""Formation control: the laws (built-in and a user's), the shapes, the
dynamics models and the replicated swarm state.

`Swarm` is the state machine every node feeds with committed entries; the
`*_command` helpers build those entries; `reference.integrate` is the
independent simulation that fault-free runs must equal bit for bit.

The names below load their module when first asked for (PEP 562), so that
reading settings -- `rafting-cluster status` does little else -- does not
load numpy and the swarm with them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what the names below are, for the type checker
    from rafting.formation.commands import (add_agent_command, close_command, decode, draw_position,
                                            formation_command, init_command, initial_positions, input_command,
                                            remove_agent_command, reshape_command, step_command)
    from rafting.formation.polygon import vertices
    from rafting.formation.settings import FormationSettings
    from rafting.formation.outcome import Outcome
    from rafting.formation.swarm import SnapshotError, Swarm
    from rafting.formation.user_law import LawError, LawMismatch
    from rafting.formation.wire import WireError

_MODULE_OF = {
    "add_agent_command": "commands",
    "close_command": "commands",
    "decode": "commands",
    "draw_position": "commands",
    "formation_command": "commands",
    "init_command": "commands",
    "initial_positions": "commands",
    "input_command": "commands",
    "remove_agent_command": "commands",
    "step_command": "commands",
    "reshape_command": "commands",
    "vertices": "polygon",
    "FormationSettings": "settings",
    "Outcome": "outcome",
    "SnapshotError": "swarm",
    "Swarm": "swarm",
    "LawError": "user_law",
    "LawMismatch": "user_law",
    "WireError": "wire",
}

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


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'rafting.formation' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"rafting.formation.{_MODULE_OF[name]}"), name)
    globals()[name] = value
    return value
