"""positions.csv rows: a learner writes only its own agent's row, and that
row must be the very row a voter writes for the agent (nodes' views are
compared text for text by `rafting-cluster check`)."""

import pytest

from rafting.formation import FormationSettings, Swarm, formation_command, init_command


@pytest.mark.parametrize("law", ["goal", "consensus"])
def test_an_agents_own_row_has_the_bits_of_its_row_among_all(law):
    s = FormationSettings(seed=3, law=law, graph="ring")
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(40), settings=s))
    for _ in range(7):
        assert swarm.apply(swarm.next_step_command()).applied
    swarm.apply(formation_command([a for a in range(40) if a != 17]))  # one agent outside: NaN goal and error
    every = {row[1]: row for row in swarm.rows()}
    for agent in range(40):
        (own,) = swarm.rows(only=agent)
        assert repr(own) == repr(every[agent])  # repr: NaN equals NaN, and every bit counts


def test_rows_of_an_unknown_agent_are_refused():
    s = FormationSettings(seed=3)
    swarm = Swarm(s)
    swarm.apply(init_command(range(3), settings=s))
    with pytest.raises(KeyError):
        swarm.rows(only=9)
