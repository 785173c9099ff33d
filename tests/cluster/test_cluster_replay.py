"""check's trajectory replay (issue 19): each built-in model's frames are
replayed from the recorded state, exactly under the goal law; a state the
model would not have made fails, velocities and headings included."""

from __future__ import annotations

import pytest

from cluster.record.check import check
from rafting.formation.models import model
from rafting.records import POSITION_FIELDS, read_rows
from tests.cluster.synthetic import build_run, write_positions


def replay(run):
    (v,) = [v for v in check(run) if v.name == "trajectory replay"]
    return v


@pytest.mark.parametrize("dynamics", ["single", "double", "unicycle"])
@pytest.mark.parametrize("law", ["goal", "consensus"])
def test_each_models_frames_replay(tmp_path, dynamics, law):
    run, _, _ = build_run(tmp_path / "run", agents=4, frames=40, dynamics=dynamics, law=law, shape="line")
    v = replay(run)
    assert v.result == "ok", v.detail
    assert f"the {dynamics} model's step" in v.detail and "160 agent-frames" in v.detail
    assert ("bit for bit" in v.detail) == (law == "goal")


@pytest.mark.parametrize("dynamics,column", [("double", "vx"), ("unicycle", "theta")])
def test_a_velocity_or_heading_the_model_would_not_have_made_fails(tmp_path, dynamics, column):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=30, dynamics=dynamics)
    columns = POSITION_FIELDS + tuple(model(dynamics).COLUMNS)
    for node in run.node_ids():
        lines = [[r[c] for c in columns] for r in read_rows(run.node_dir(node) / "positions.csv")]
        for line in lines:
            if line[0] == "12" and line[1] == "2":
                line[columns.index(column)] = repr(float(line[columns.index(column)]) * (1 + 1e-9))
        write_positions(run, node, lines, columns)
    v = replay(run)
    assert v.result == "fail" and "frame 12 agent 2" in v.detail, v.detail


def test_a_user_law_is_not_replayed(tmp_path):
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parents[2] / "examples"))
    try:
        run, _, _ = build_run(tmp_path / "run", agents=3, frames=5, law="my_law:saturated")
    finally:
        sys.path.remove(str(Path(__file__).parents[2] / "examples"))
    v = replay(run)
    assert v.skipped and "my_law:saturated" in v.detail
