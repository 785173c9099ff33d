"""Formation changes and agent control: Scenarios B, C and G of SCENARIOS.md."""

import math

import numpy as np
import pytest

from rafting.formation import (
    FormationSettings,
    Swarm,
    add_agent_command,
    formation_command,
    init_command,
    input_command,
    vertices,
)


def started(agents, positions=None, **kw):
    s = FormationSettings(seed=21, **kw)
    swarm = Swarm(s)
    assert swarm.apply(init_command(agents, positions, settings=s))
    return swarm


def run(swarm, frames):
    for _ in range(frames):
        assert swarm.apply(swarm.next_step_command())


def test_closing_a_frame_moves_the_agents_that_sent_input_and_not_the_missing_one():
    # Scenario B: agent 0's process is down; its vertex stays empty.
    swarm = started(range(4), control="agents")
    x0 = swarm.positions
    u = swarm.control_inputs()
    for a in (1, 2, 3):
        assert swarm.apply(swarm.next_input_command(a))
    out = swarm.apply(swarm.next_close_command())
    assert out.applied and swarm.frame == 1 and "no input from [0]" in out.reason
    x1 = swarm.positions
    assert x1[0].tobytes() == x0[0].tobytes()
    assert x1[1:].tobytes() == (x0[1:] + u[1:] * 0.1).tobytes()
    assert swarm.pending == {}


def test_an_input_for_a_closed_frame_or_a_duplicate_is_ignored():
    swarm = started(range(3), control="agents")
    late = swarm.next_input_command(0)
    assert swarm.apply(swarm.next_input_command(1))
    dup = swarm.apply(input_command(1, swarm.epoch, 1, (9.0, 9.0)))
    assert not dup.applied and "duplicate" in dup.reason
    assert swarm.apply(swarm.next_close_command())
    before = swarm.snapshot()
    assert "stale frame 1" in swarm.apply(late).reason
    assert "stale frame 1" in swarm.apply(input_command(1, swarm.epoch, 1, (0.0, 0.0))).reason
    assert not swarm.apply(input_command(2, swarm.epoch, 7, (0.0, 0.0)))  # no such agent
    assert swarm.snapshot() == before


def test_a_frozen_agent_under_agent_control_keeps_a_constant_error():
    swarm = started(range(4), control="agents")
    e0 = swarm.errors()[0]
    for _ in range(80):
        for a in (1, 2, 3):
            swarm.apply(swarm.next_input_command(a))
        swarm.apply(swarm.next_close_command())
    e = swarm.errors()
    assert e[0] == e0 and np.all(e[1:] < 0.01)
    assert np.allclose(swarm.goals(), vertices(4))  # goals never change


def test_failed_agent_leaving_switches_the_survivors_to_a_regular_triangle():
    # Scenario C: agent 0 (the leader) fails at frame 35 and leaves the formation.
    swarm = started(range(4))
    run(swarm, 35)
    frozen = swarm.position(0)
    err_before = swarm.errors()
    assert swarm.apply(formation_command([1, 2, 3]))
    g = swarm.goals()
    assert np.isnan(g[0]).all() and np.isnan(swarm.errors()[0])
    tri = g[1:]
    sides = np.linalg.norm(tri - np.roll(tri, -1, axis=0), axis=1)
    assert np.allclose(sides, math.sqrt(3)) and np.allclose(np.linalg.norm(tri, axis=1), 1.0)
    assert np.allclose(tri.mean(axis=0), 0.0)
    assert np.all(swarm.errors()[1:] > err_before[1:])  # the jump at the switch
    assert np.all(swarm.control_inputs()[0] == 0.0)
    run(swarm, 87)
    assert swarm.position(0).tobytes() == frozen.tobytes()
    assert np.max(swarm.errors()[1:]) < 1e-3
    assert [r[1] for r in swarm.rows()] == [0, 1, 2, 3]


def test_join_switches_from_triangle_to_square_with_the_papers_error_jumps():
    # Scenario G: at the switch each agent's error is the distance from its
    # triangle vertex to its new square vertex.
    swarm = started(range(3), positions=vertices(3))
    assert np.max(swarm.errors()) < 1e-15
    assert swarm.apply(add_agent_command(3, (2.0, -2.0)))
    assert swarm.formation == (0, 1, 2, 3)
    np.testing.assert_allclose(swarm.errors()[:3], [0.2611, 0.7654, 1.2175], atol=5e-5)
    assert np.allclose(swarm.goals(), vertices(4))


def test_join_at_frame_57_from_random_starts_then_decay_by_0_9():
    swarm = started(range(3))
    run(swarm, 57)
    residual = swarm.errors()
    swarm.apply(add_agent_command(3, (2.0, -2.0)))
    jump = swarm.errors()
    assert np.all(np.abs(jump[:3] - [0.2611, 0.7654, 1.2175]) <= residual + 5e-5)
    run(swarm, 63)
    np.testing.assert_allclose(swarm.errors(), jump * 0.9 ** 63, rtol=1e-9)
    assert np.allclose(swarm.positions, vertices(4), atol=1e-2)


def test_rows_carry_frame_agent_position_goal_and_error():
    swarm = started([4, 9])
    (frame, agent, x, y, gx, gy, err), _ = swarm.rows()
    assert (frame, agent) == (0, 4)
    assert (gx, gy) == tuple(vertices(2)[0])
    assert err == pytest.approx(math.hypot(x - gx, y - gy))
