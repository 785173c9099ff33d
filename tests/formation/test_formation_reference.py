"""Fault-free frames equal a plain numpy simulation of the law exactly (DESIGN: targets)."""


import numpy as np
import pytest

from rafting.formation import FormationSettings, Swarm, formation_command, init_command, initial_positions
from rafting.formation.reference import integrate


def run_leader(settings, agents, frames):
    swarm = Swarm(settings)
    assert swarm.apply(init_command(agents, settings=settings))
    states = [swarm.positions]
    for _ in range(frames):
        assert swarm.apply(swarm.next_step_command())
        states.append(swarm.positions)
    return swarm, np.array(states)


def assert_bit_identical(a, b):
    assert a.shape == b.shape
    assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("n", [1, 3, 4, 5])
def test_goal_law_through_commands_equals_reference_bit_for_bit(n):
    s = FormationSettings(seed=11)
    _, traj = run_leader(s, range(n), 122)
    assert_bit_identical(traj, integrate(s, initial_positions(s, range(n)), 122))


@pytest.mark.parametrize("graph,n", [("complete", 3), ("complete", 5), ("ring", 5), ("ring", 6), ("ring", 2)])
def test_consensus_law_through_commands_equals_reference_bit_for_bit(graph, n):
    s = FormationSettings(law="consensus", graph=graph, seed=3)
    _, traj = run_leader(s, range(n), 120)
    assert_bit_identical(traj, integrate(s, initial_positions(s, range(n)), 120))


@pytest.mark.parametrize("law", ["goal", "consensus"])
def test_agent_control_without_faults_equals_reference_bit_for_bit(law):
    s = FormationSettings(law=law, control="agents", seed=5, k=1.5, dt=0.05, radius=2.0, center=(1.0, -1.0))
    agents = [2, 7, 9, 30]
    swarm = Swarm(s)
    assert swarm.apply(init_command(agents, settings=s))
    states = [swarm.positions]
    for _ in range(60):
        for a in reversed(agents):  # arrival order does not matter
            assert swarm.apply(swarm.next_input_command(a))
        assert swarm.apply(swarm.next_close_command())
        states.append(swarm.positions)
    assert_bit_identical(np.array(states), integrate(s, initial_positions(s, agents), 60))


def test_goal_tracking_error_shrinks_by_exactly_0_9_per_frame():
    s = FormationSettings(seed=1)
    swarm = Swarm(s)
    swarm.apply(init_command(range(4), settings=s))
    e = swarm.errors()
    for _ in range(60):
        swarm.apply(swarm.next_step_command())
        e_next = swarm.errors()
        np.testing.assert_allclose(e_next / e, 0.9, rtol=1e-12)
        e = e_next


def test_goal_tracking_settles_within_5_percent_in_29_frames():
    # 0.9^28 = 0.052, 0.9^29 = 0.047.
    s = FormationSettings(seed=2)
    swarm, _ = run_leader(s, range(3), 29)
    start = np.linalg.norm(initial_positions(s, range(3)) - swarm.goals(), axis=1)
    assert np.all(swarm.errors() <= 0.05 * start)


def test_consensus_keeps_the_centroid_and_converges_to_the_polygon_there():
    s = FormationSettings(law="consensus", seed=4, center=(5.0, 5.0))
    x0 = initial_positions(s, range(5))
    swarm, traj = run_leader(s, range(5), 200)
    assert np.allclose(traj.mean(axis=1), x0.mean(axis=0), atol=1e-12)
    assert np.max(swarm.errors()) < 1e-8
    g = swarm.goals()
    assert np.allclose(g.mean(axis=0), x0.mean(axis=0))
    assert np.allclose(np.linalg.norm(g - g.mean(axis=0), axis=1), 1.0)


def test_reference_segments_chain_across_a_formation_change():
    # Scenario C re-integrated: square until frame 35, then agent 0 leaves.
    s = FormationSettings(seed=9)
    swarm, first = run_leader(s, range(4), 35)
    assert swarm.apply(formation_command([1, 2, 3]))
    for _ in range(87):
        assert swarm.apply(swarm.next_step_command())
    ref = integrate(s, initial_positions(s, range(4)), 35)
    ref = integrate(s, ref[-1], 87, in_formation=[False, True, True, True])
    assert_bit_identical(swarm.positions, ref[-1])
    assert_bit_identical(first[-1], ref[0])
