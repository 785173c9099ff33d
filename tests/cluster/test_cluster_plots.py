"""cluster/plots.py: the four panels and the overview are drawn to PNG files."""

from __future__ import annotations

import pytest

from cluster import plots, report
from tests.cluster.synthetic import build_run, failover_events

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def run(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    failover_events(run)
    report.finish(run)
    return run


def test_draw_all_writes_the_four_panels_and_the_overview(run):
    written = plots.draw_all(run)
    names = sorted(p.name for p in written)
    assert names == ["errors.png", "final_positions.png", "overview.png", "positions.png", "trajectories.png"]
    for path in written:
        assert path.parent == run.figures and path.read_bytes().startswith(PNG) and path.stat().st_size > 10_000


def test_marks_come_from_the_events(run):
    data = plots.load(run)
    assert data.leader_changes == [(0, 0), (35, 1), (39, 2)]
    assert data.faults == [(35, 0)] and data.recoveries == [(50, 0)]
    assert data.x.shape == (81, 3) and list(data.frames) == list(range(81))


def test_every_nodes_view_can_be_drawn_in_panel_a(run):
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    plots.final_positions(plots.load(run), ax, node_views=True)
    circles = [ln for ln in ax.lines if ln.get_marker() == "o" and ln.get_markerfacecolor() == "none"]
    assert len(circles) == 3 * 3 * 2 + 1  # 3 nodes × 3 agents × (start, end), and the legend's proxy


def test_a_run_without_frames_draws_nothing(tmp_path):
    run, _, _ = build_run(tmp_path / "run", frames=0, nodes=0)
    assert plots.draw_all(run) == []
