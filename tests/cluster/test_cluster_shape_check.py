"""check's final-formation verdict judges the shape that ran (issue 19):
the settings' shape, with the run's reshapes laid over it; and the reshape
action of scenario files and the verb."""

from __future__ import annotations

import pytest

from cluster.actions import Action, ActionError
from cluster.record.shape_check import shape_that_ran
from rafting.formation import FormationSettings
from rafting.records import POSITION_FIELDS, read_rows
from rafting.settings import ClusterSettings, Settings
from tests.cluster.synthetic import build_run, event, line, printed, write_events, write_positions



def test_a_converged_grid_passes_as_a_three_by_three_grid(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=9, frames=150, shape="grid", spacing=0.5)
    ok, lines = printed(run, expected_order=9)
    assert ok, "\n".join(lines)
    assert "a grid of 9 agents, expected 9 (3 × 3 grid, spacing 0.5" in line(lines, "final formation")
    assert not any("final polygon" in x for x in lines)


@pytest.mark.parametrize("shape", ["line", "wedge", "points"])
def test_each_shape_passes_its_own_verdict(tmp_path, shape):
    run, _, _ = build_run(tmp_path / "run", agents=4, frames=150, shape=shape,
                          points=((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)))
    ok, lines = printed(run)
    assert ok and line(lines, "final formation").startswith("[ok]") and f"a {shape} of 4" in line(lines, "final formation")


def test_goals_off_the_shape_fail(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=9, frames=150, shape="grid")
    for node in run.node_ids():
        rows = [[r[f] for f in POSITION_FIELDS] for r in read_rows(run.node_dir(node) / "positions.csv")]
        rows[-1][4] = repr(float(rows[-1][4]) + 0.3)  # the last agent's goal_x, and its position with it
        rows[-1][2] = repr(float(rows[-1][2]) + 0.3)
        write_positions(run, node, rows)
    ok, lines = printed(run)
    assert not ok and "the goals are 0.3 off the grid's points" in line(lines, "final formation")


def test_the_shape_that_ran_is_the_settings_with_the_runs_reshapes(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=5, frames=150, shape="line", spacing=0.75)
    # Claim the run was set up as a polygon: without a reshape it is judged (and fails) as one.
    run.config_file.write_text(Settings(cluster=ClusterSettings(agents=5)).to_toml())
    ok, lines = printed(run)
    assert not ok and "off the polygon's vertices" in line(lines, "final polygon")
    # With the reshape the supervisor recorded, as `reshape --shape line --spacing 0.75` words it:
    words = Action.from_dict({"do": "reshape", "shape": "line", "spacing": 0.75}).describe()
    write_events(run, None, [(1.0, 10, "reshape", 0, 1, f"{words}: the formation is now a line")])
    ok, lines = printed(run)
    assert ok and "a line of 5 agents" in line(lines, "final formation"), "\n".join(lines)


def test_reshape_words_read_back_exactly_points_too():
    action = Action.from_dict({"do": "reshape", "shape": "points", "points": [[0.1, -2], [3, 1e-3]],
                               "heading": 12.5, "frame": 30})
    e = event(1.0, 30, "reshape", 0, 1, action.describe() + ": done")
    from rafting.records import Event
    parsed = Event.parse(dict(zip(("time_s", "wall_time", "frame", "type", "node", "address", "term", "detail"),
                                  map(str, e))), None)
    s = shape_that_ran(FormationSettings(), [parsed])
    assert (s.shape, s.heading, s.points) == ("points", 12.5, ((0.1, -2.0), (3.0, 0.001)))
    assert Action.from_dict(action.to_dict()) == action


@pytest.mark.parametrize("data,message", [
    ({"do": "reshape"}, "reshape needs a shape"),
    ({"do": "kill", "node": 1, "shape": "grid"}, "belong(s) to a reshape, not to kill"),
    ({"do": "reshape", "shape": "grid", "spacing": "wide"}, "spacing must be a number"),
    ({"do": "reshape", "shape": "points", "points": [[1, 2, 3]]}, "points must be a list of"),
    ({"do": "reshape", "shape": 3}, "shape must be a string"),
])
def test_a_reshape_action_that_cannot_be_understood_is_refused_clearly(data, message):
    with pytest.raises(ActionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Action.from_dict(data)
