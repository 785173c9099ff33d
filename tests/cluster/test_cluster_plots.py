"""cluster/record/plots.py: the four panels and the overview are drawn to PNG files."""

from __future__ import annotations

import pytest

from cluster.record import plots

from cluster.record import report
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
    assert names == ["errors.png", "final_positions.png", "overview.png", "positions.png", "timeline.png",
                     "trajectories.png"]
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


# --- issue 11, item 14: figures people would rather look at -------------------------------------


def _panels(data):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.8, 9.6), layout="constrained")
    axes = fig.subplots(2, 2).flat
    for ax, panel in zip(axes, plots.PANELS.values()):
        plots._draw(panel, data, ax, False)
    fig.canvas.draw() if hasattr(fig.canvas, "draw") else None
    return fig, fig.axes


def test_panels_a_and_b_keep_one_scale_for_x_and_y(run):
    fig, (a, b, c, d) = _panels(plots.load(run))
    for ax in (a, b):
        assert ax.get_aspect() == 1.0 and ax.get_adjustable() == "datalim"  # the box keeps its shape


def test_the_goal_marker_lies_beneath_the_agents_dots(run):
    _, (a, *_) = _panels(plots.load(run))
    goal = next(line for line in a.get_lines() if line.get_label() == "goal")
    agents = [line for line in a.get_lines() if line.get_label().startswith("agent ")]
    assert agents and all(line.get_zorder() > goal.get_zorder() for line in agents)
    assert goal.get_markersize() > max(line.get_markersize() for line in agents)  # the dot sits inside its cross


def test_the_legends_over_time_sit_outside_the_axes(run):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig, (_, _, c, d) = _panels(plots.load(run))
    FigureCanvasAgg(fig).draw()
    for ax in (c, d):
        box = ax.get_legend().get_window_extent()
        assert box.x0 >= ax.get_window_extent().x1  # right of the axes: it covers no curve


def test_the_title_names_the_scenario_and_counts_the_agents_in_the_formation(run):
    with open(run.config_file, "a") as f:
        f.write('\n[scenario]\nname = "F"\nframes = 80\n')
    assert plots.load(run).title.startswith("Scenario F: 3 agents in the formation")


def test_an_agent_that_left_is_not_counted_in_the_title(tmp_path):
    import math

    run, positions, _ = build_run(tmp_path / "run", agents=3, frames=20)
    rows = [r for f in sorted(positions) for r in positions[f]]
    last = max(positions)
    # agent 2 out of the formation in the last frame: no goal (NaN), as a node that left is written
    rows = [r if not (r[0] == last and r[1] == 2) else (r[0], r[1], r[2], r[3], math.nan, math.nan, math.nan)
            for r in rows]
    from tests.cluster.synthetic import write_positions
    for node in range(3):
        write_positions(run, node, rows)
    assert "2 agents in the formation" in plots.load(run).title


# --- item 15: the formation as a film -------------------------------------------------------------


def test_animate_writes_a_gif_with_the_leader_the_events_and_the_frame(run, monkeypatch):
    from PIL import Image

    from cluster.record import animate

    monkeypatch.setattr(animate, "MAX_FRAMES", 12)  # a short film is enough to see the code path
    marks = animate.happenings(report.collect_events(run))
    assert [(h.frame, h.node, h.down) for h in marks] == [(35, 0, True), (50, 0, False)]
    data = plots.load(run)
    rows = animate.picks(data.frames, {35, 50})
    assert len(rows) <= 14 and {int(data.frames[r]) for r in rows} >= {0, 35, 50, 80}
    written = animate.write(run, data)
    gif = run.figures / "formation.gif"
    assert written[0] == gif and gif.stat().st_size < 2_000_000
    with Image.open(gif) as im:
        assert len(rows) <= im.n_frames <= len(rows) + 1  # one picture a sampled frame (+ the initial draw)
        im.seek(0)
        first = im.convert("RGB").copy()
        im.seek(im.n_frames - 1)
        assert first.tobytes() != im.convert("RGB").tobytes()  # the agents moved


def test_plot_animate_from_the_command_line(run, capsys, monkeypatch):
    from cluster.record import animate
    from cluster.cli import main

    monkeypatch.setattr(animate, "MAX_FRAMES", 6)
    assert main(["plot", str(run.path), "--animate"]) == 0
    assert "formation.gif" in capsys.readouterr().out


# --- issue 19: any shape, any model ---------------------------------------------------------------


@pytest.mark.parametrize("agents,shape", [(2, "polygon"), (5, "line")])
def test_collinear_goals_leave_a_readable_equal_aspect_frame(tmp_path, agents, shape):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    run, _, _ = build_run(tmp_path / "run", agents=agents, frames=100, shape=shape)
    fig, (a, b, _, _) = _panels(plots.load(run))
    FigureCanvasAgg(fig).draw()
    for ax in (a, b):
        box = ax.get_window_extent()
        assert box.height > 0.6 * box.width  # not a sliver (`up --agents 2` drew one)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert abs((x1 - x0) / box.width - (y1 - y0) / box.height) < 1e-6 * (x1 - x0)  # one unit, one length


def test_unicycles_headings_are_drawn_and_written_to_the_runs_positions(tmp_path):
    from rafting.records import read_rows

    run, positions, _ = build_run(tmp_path / "run", agents=3, frames=60, dynamics="unicycle")
    report.finish(run)
    rows = list(read_rows(run.positions_file))
    assert "theta" in rows[0] and float(rows[-1]["theta"]) == positions[60][-1][7]
    data = plots.load(run)
    assert data.theta is not None and data.theta[-1].tolist() == [r[7] for r in positions[60]]
    _, (a, *_) = _panels(data)
    arrows = [c for c in a.collections if c.get_label() == "heading"]
    assert len(arrows) == 1 and len(arrows[0].get_offsets()) == 3
    assert "unicycles" in data.title and "(polygon" in data.title


def test_a_double_integrators_velocities_follow_the_runs_columns(tmp_path):
    from rafting.records import read_rows

    run, positions, _ = build_run(tmp_path / "run", agents=2, frames=10, dynamics="double")
    report.finish(run)
    first = next(iter(read_rows(run.positions_file)))
    assert list(first)[-3:] == ["error", "vx", "vy"]
    assert plots.load(run).theta is None
