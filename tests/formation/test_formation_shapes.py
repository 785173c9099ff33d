"""Shapes (issue 19): each shape's goals for n agents, a join re-forming the
shape for the new count, and a reshape entry replicated like any formation change."""

import math

import numpy as np
import pytest

from rafting.formation import (
    FormationSettings,
    Swarm,
    add_agent_command,
    formation_command,
    init_command,
    remove_agent_command,
    reshape_command,
    vertices,
)
from rafting.formation import shapes
from rafting.formation.shapes.grid import shape_of


def goals(n, **kw):
    return np.array(shapes.goals(FormationSettings(**kw), n))


def test_polygon_is_the_default_and_the_regular_polygon_of_before():
    assert FormationSettings().shape == "polygon"
    assert goals(5).tobytes() == vertices(5).tobytes()
    assert goals(4, radius=2.0, center=(1.0, -1.0)).tobytes() == vertices(4, 2.0, (1.0, -1.0)).tobytes()


def test_a_line_is_spaced_along_its_heading_and_centred():
    g = goals(6, shape="line", spacing=0.5, center=(1.0, 2.0))
    assert np.allclose(g[:, 1], 2.0) and np.allclose(np.diff(g[:, 0]), 0.5)
    assert np.allclose(g.mean(axis=0), (1.0, 2.0))
    g = goals(3, shape="line", spacing=2.0, heading=90.0)
    assert np.allclose(g, [[0, -2], [0, 0], [0, 2]])


def test_nine_agents_make_a_three_by_three_grid():
    g = goals(9, shape="grid", spacing=1.0)
    assert sorted(set(np.round(g[:, 0], 9))) == [-1.0, 0.0, 1.0]
    assert sorted(set(np.round(g[:, 1], 9))) == [-1.0, 0.0, 1.0]
    assert len({tuple(p) for p in np.round(g, 9)}) == 9
    assert shape_of(9) == (3, 3) and shape_of(10) == (4, 3) and shape_of(1) == (1, 1) and shape_of(2) == (2, 1)
    assert np.allclose(goals(4, shape="grid", spacing=2.0), [[-1, 1], [1, 1], [-1, -1], [1, -1]])


def test_a_wedge_has_its_apex_at_the_centre_and_two_mirrored_arms():
    g = goals(5, shape="wedge", spacing=1.0)  # heading 0: pointing along +x
    assert np.allclose(g[0], (0, 0))
    assert np.allclose(g[1], (-math.sqrt(0.5), math.sqrt(0.5))) and np.allclose(g[2], (-math.sqrt(0.5), -math.sqrt(0.5)))
    assert np.allclose(g[3], 2 * g[1]) and np.allclose(g[4], 2 * g[2])
    up = goals(3, shape="wedge", spacing=1.0, heading=90.0)  # pointing along +y: the arms trail below
    assert np.all(up[1:, 1] < 0) and np.isclose(up[1, 0], -up[2, 0])


def test_points_are_the_goals_and_too_few_points_are_refused_clearly():
    pts = ((0.0, 0.0), (1.0, 0.5), (3.0, -2.0))
    assert goals(2, shape="points", points=pts).tolist() == [[0.0, 0.0], [1.0, 0.5]]
    s = FormationSettings(shape="points", points=pts)
    s.validate(3)
    with pytest.raises(ValueError, match="gives 3 point.*4 agents; give at least 4"):
        s.validate(4)
    with pytest.raises(ValueError, match='shape "points" needs points'):
        FormationSettings(shape="points").validate()
    with pytest.raises(ValueError, match="points must be a list of"):
        FormationSettings(points=((0.0, math.nan),)).validate()
    with pytest.raises(ValueError, match="shape must be one of"):
        FormationSettings(shape="star").validate()


@pytest.mark.parametrize("shape", list(shapes.SHAPES))
def test_a_join_and_a_leave_re_form_the_current_shape_for_the_new_count(shape):
    s = FormationSettings(shape=shape, points=tuple((float(i), float(i * i)) for i in range(8)))
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(4), settings=s))
    assert swarm.apply(add_agent_command(7, (0.5, 0.5)))
    assert swarm.goals().tobytes() == shapes.goals(s, 5).tobytes()
    assert swarm.apply(remove_agent_command(1)) and swarm.apply(formation_command([0, 2, 3]))
    g = swarm.goals()
    assert g[[0, 1, 2]].tobytes() == shapes.goals(s, 3).tobytes() and np.isnan(g[3]).all()


def test_a_points_swarm_refuses_a_join_beyond_its_points():
    s = FormationSettings(shape="points", points=((0.0, 0.0), (1.0, 0.0)))
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(2), settings=s))
    out = swarm.apply(add_agent_command(5, (0.0, 1.0)))
    assert not out and "give at least 3" in out.reason and swarm.agents == (0, 1)


def test_reshape_is_an_entry_that_bumps_the_epoch_and_voids_a_stale_step():
    swarm = Swarm()
    assert swarm.apply(init_command(range(9)))
    stale = swarm.next_step_command()
    epoch = swarm.epoch
    out = swarm.apply(reshape_command("grid", spacing=0.5))
    assert out and out.kind == "reshape" and swarm.epoch == epoch + 1
    assert swarm.settings.shape == "grid" and swarm.settings.spacing == 0.5
    assert swarm.goals().tobytes() == shapes.goals(swarm.settings, 9).tobytes()
    assert not swarm.apply(stale)  # computed for the polygon
    assert not swarm.apply(reshape_command("grid", spacing=0.5))  # unchanged: no bump
    assert swarm.epoch == epoch + 1
    for _ in range(150):
        assert swarm.apply(swarm.next_step_command())
    assert np.max(swarm.errors()) < 1e-5


@pytest.mark.parametrize("args,reason", [(("hexagon",), "shape must be one of"),
                                         (("points", 1.0, 0.0, [[0, 0]]), "give at least 3"),
                                         (("line", -1.0), "spacing must be"),])
def test_a_reshape_it_cannot_take_is_refused_on_every_node_alike(args, reason):
    swarm = Swarm()
    assert swarm.apply(init_command(range(3)))
    before = swarm.digest()
    out = swarm.apply(reshape_command(*args))
    assert not out and reason in out.reason and swarm.digest() == before


def test_reshape_survives_a_snapshot():
    swarm = Swarm()
    assert swarm.apply(init_command(range(4)))
    assert swarm.apply(reshape_command("wedge", 0.75, 30.0))
    back = Swarm.restore(swarm.snapshot())
    assert back.settings == swarm.settings and back.digest() == swarm.digest()
