"""Dynamics models (issue 19): each model's step through replicated commands
equals its scalar numpy reference bit for bit, its extra state is in the
snapshot and the digest, and `validate` refuses unstable gains naming one
that works."""

import math
import re

import numpy as np
import pytest

from rafting.formation import FormationSettings, Swarm, add_agent_command, init_command, initial_positions
from rafting.formation.commands import initial_extra
from rafting.formation.models import MODELS
from rafting.formation.reference import integrate_state

MODELS_AND_LAWS = [(m, law) for m in MODELS for law in ("goal", "consensus")]


def run(settings, agents, frames):
    swarm = Swarm(settings)
    assert swarm.apply(init_command(agents, settings=settings))
    xs, zs = [swarm.positions], [swarm.extra]
    for _ in range(frames):
        if settings.control == "leader":
            assert swarm.apply(swarm.next_step_command())
        else:
            for a in reversed(agents):
                assert swarm.apply(swarm.next_input_command(a))
            assert swarm.apply(swarm.next_close_command())
        xs.append(swarm.positions)
        zs.append(swarm.extra)
    return swarm, np.array(xs), np.array(zs)


@pytest.mark.parametrize("control", ["leader", "agents"])
@pytest.mark.parametrize("dynamics,law", MODELS_AND_LAWS)
def test_each_model_through_commands_equals_its_reference_bit_for_bit(dynamics, law, control):
    s = FormationSettings(dynamics=dynamics, law=law, control=control, seed=4, k=0.8, shape="line")
    agents = [0, 1, 2, 3, 4]
    _, xs, zs = run(s, agents, 120)
    rx, rz = integrate_state(s, initial_positions(s, agents), 120)
    assert xs.tobytes() == rx.tobytes()
    assert zs.tobytes() == rz.tobytes()


@pytest.mark.parametrize("dynamics", list(MODELS))
def test_each_model_converges_to_its_shape(dynamics):
    s = FormationSettings(dynamics=dynamics, shape="grid", spacing=0.8)
    swarm, _, _ = run(s, list(range(9)), 400)
    assert np.max(swarm.errors()) < 1e-3, swarm.errors()


def test_the_reference_would_see_a_frame_stepped_by_the_wrong_model():
    s = FormationSettings(dynamics="double", seed=2)
    _, xs, _ = run(s, [0, 1, 2], 5)
    wrong, _ = integrate_state(FormationSettings(dynamics="single", seed=2), initial_positions(s, [0, 1, 2]), 5)
    assert xs[1:].tobytes() != wrong[1:].tobytes()


def test_the_double_integrator_keeps_its_velocity_in_the_state_and_the_digest():
    s = FormationSettings(dynamics="double")
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(3), settings=s))
    assert swarm.extra.shape == (3, 2) and not swarm.extra.any()  # starts at rest
    for _ in range(3):
        swarm.apply(swarm.next_step_command())
    back = Swarm.restore(swarm.snapshot())
    assert back.extra.tobytes() == swarm.extra.tobytes() and back.digest() == swarm.digest()
    # Two states with the same positions and different velocities differ in digest.
    other = Swarm.restore(swarm.snapshot())
    other._extra = other._extra + 1.0
    other._digest = None
    assert other.digest() != swarm.digest()
    assert swarm.apply(add_agent_command(8, (0.0, 0.0)))  # a joiner starts at rest
    assert swarm.extra.shape == (4, 2) and not swarm.extra[-1].any()


def test_unicycle_headings_are_drawn_from_the_seed_and_obey_the_speed_limits():
    s = FormationSettings(dynamics="unicycle", v_max=0.3, omega_max=0.5, seed=9)
    z = initial_extra(s, [0, 1, 2])
    assert z.shape == (3, 1) and len(set(z[:, 0])) == 3 and np.all(np.abs(z) <= math.pi)
    assert initial_extra(s, [2]).tobytes() == z[2:].tobytes()  # per agent, not per count
    swarm, xs, zs = run(s, [0, 1, 2], 50)
    step = np.linalg.norm(np.diff(xs, axis=0), axis=2)
    turn = np.abs(np.diff(zs[:, :, 0], axis=0))
    assert step.max() <= 0.3 * s.dt * (1 + 1e-12) and turn.max() <= 0.5 * s.dt * (1 + 1e-12)
    assert step.max() > 0.9 * 0.3 * s.dt  # the cap is reached, not just respected


def test_a_missing_unicycle_input_leaves_the_agent_where_it_is():
    s = FormationSettings(dynamics="unicycle", control="agents")
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(3), settings=s))
    x0, z0 = swarm.positions, swarm.extra
    assert swarm.apply(swarm.next_input_command(0)) and swarm.apply(swarm.next_close_command())
    assert swarm.positions[1:].tobytes() == x0[1:].tobytes() and swarm.extra[1:].tobytes() == z0[1:].tobytes()


def _suggested(message):
    return float(re.search(r"use (?:k|damping) ?[<=] ?([0-9.e+-]+)", message).group(1))


@pytest.mark.parametrize("bad", [dict(dynamics="double", k=450.0),
                                 dict(dynamics="double", k=100.0, damping=15.0),
                                 dict(dynamics="unicycle", k=25.0),
                                 dict(dynamics="single", k=25.0)])
def test_an_unstable_gain_is_refused_with_a_gain_that_works(bad):
    s = FormationSettings(**bad)
    with pytest.raises(ValueError, match="unstable") as err:
        s.validate(4)
    k = _suggested(str(err.value)) * 0.99
    FormationSettings(**(bad | {"k": k})).validate(4)


def test_the_double_integrator_refuses_no_damping_and_too_much_naming_what_works():
    with pytest.raises(ValueError, match=r"0 < damping·dt < 2.*use damping=2") as err:
        FormationSettings(dynamics="double", damping=0.0).validate()
    FormationSettings(dynamics="double", damping=_suggested(str(err.value))).validate()
    with pytest.raises(ValueError, match=r"use damping < 20"):
        FormationSettings(dynamics="double", damping=25.0).validate()


def test_the_double_integrator_consensus_bound_grows_tighter_with_the_formation():
    s = FormationSettings(dynamics="double", law="consensus", k=40.0)
    s.validate(3)
    with pytest.raises(ValueError, match=r"consensus law on a complete graph of 30 agents") as err:
        s.validate(30)
    FormationSettings(dynamics="double", law="consensus", k=_suggested(str(err.value)) * 0.99).validate(30)


@pytest.mark.parametrize("dynamics", list(MODELS))
def test_a_gain_just_inside_the_bound_really_converges_and_one_outside_really_does_not(dynamics):
    # The bound is the truth, not a guess: the closed form against the simulation itself.
    s = FormationSettings(dynamics=dynamics, k=1000.0, v_max=1e9, omega_max=1e9)
    with pytest.raises(ValueError) as err:
        s.validate(3)
    bound = _suggested(str(err.value))
    inside = FormationSettings(dynamics=dynamics, k=bound * 0.95, v_max=1e9, omega_max=1e9)
    swarm, _, _ = run(inside, [0, 1, 2], 3000)
    assert np.max(swarm.errors()) < 1e-3
    if dynamics != "unicycle":  # unicycle error is projected and capped: it cannot blow up
        outside = FormationSettings(dynamics=dynamics, k=bound * 1.05, v_max=1e9, omega_max=1e9)
        swarm = Swarm(inside)
        swarm.apply(init_command([0, 1, 2], settings=outside))
        swarm._settings = outside  # bypass validate: what the refusal protects from
        e0 = np.max(swarm.errors())
        for _ in range(300):
            swarm.apply(swarm.next_step_command())
        assert np.max(swarm.errors()) > e0


@pytest.mark.parametrize("dynamics,columns", [("single", ()), ("double", ("vx", "vy")), ("unicycle", ("theta",))])
def test_positions_rows_keep_their_columns_and_gain_the_models_state_after_them(tmp_path, dynamics, columns):
    from rafting.records import POSITION_FIELDS, NumberLog, read_rows
    s = FormationSettings(dynamics=dynamics)
    swarm, _, _ = run(s, [0, 1, 2], 3)
    rows = swarm.rows()
    assert [r[:7] for r in rows] == [r[:7] for r in swarm.rows()] and len(rows[0]) == 7 + len(columns)
    assert [list(r[7:]) for r in rows] == swarm.extra.tolist()
    assert swarm.rows(only=1) == [rows[1]]
    log = NumberLog(tmp_path / "positions.csv", POSITION_FIELDS + columns)
    log.write_many(rows)
    log.close()
    with open(tmp_path / "positions.csv", "a") as f:
        f.write("3,7,0.5\n")  # a torn line: too few fields
    torn = []
    back = list(read_rows(tmp_path / "positions.csv", torn))
    assert len(back) == 3 and len(torn) == 1
    assert [float(back[1][c]) for c in columns] == list(rows[1][7:])
