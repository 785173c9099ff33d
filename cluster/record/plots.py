"""The four panels of every scenario's figure (SCENARIOS.md), drawn from a run directory.

(a) final positions of the agents (dots) over their goals (red ×, drawn
beneath and larger, so a converged agent sits inside its cross); (b) the
trajectories from start (▲) to end (▼); (c) x (solid) and y (dashed) over
frames; (d) each agent's error ‖x_i − g_i‖ over frames.  On (c) and (d) a
leader change is a ● in the new leader's colour on that agent's curve (agent
i is node i), an injected fault a black × on the failed agent's curve and a
restart a black +, and the links' marks (cluster/record/link_marks.py).  The
horizontal axis counts frames, not seconds: frame time is replicated state and
stands still during an election, so the curves show no gap where the wall clock had one.

Scenario E asks for every node's own view in (a): with `node_views` each node
draws its first and last view of each agent as a circle, one size per node,
so n nodes that agree give n concentric rings per agent.

One function per panel, each drawing onto a given Axes from a `PlotData`;
`draw_all` saves each panel to its own PNG and all four to overview.png.
Figures are made without pyplot (no global state; the Agg canvas renders).
Panels (a) and (b) keep x and y at one scale (a square looks square) in a
readable frame for any shape, a line too; (a) draws the unicycles' headings
as arrows, and (a) and (b) the shape's goals; the
legends of (c) and (d) sit outside the axes, where they hide no curve.  The
title names the scenario (or the run) and counts the agents in the formation
at the end -- a node that left is not one of them.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from cluster.record import link_marks, raft_timeline
from cluster.record.run import Run
from cluster.record.shape_check import shape_that_ran
from cluster.record.trajectory import NodeView
from cluster.rundir import RunDir
from cluster.record.trajectory import final_state, in_formation
from rafting.records import VALUE_FIELDS

log = logging.getLogger(__name__)

TIME_LABEL = "Time (frames of dt)"
LEGEND_AGENTS = 10
"""Agents named in a legend (more would hide the plot)."""


@dataclass
class PlotData:
    """A run's trajectory as arrays: row r is frames[r], column c is agents[c];
    NaN where an agent does not exist (yet, or any more) or has no goal."""

    frames: np.ndarray
    agents: list[int]
    x: np.ndarray
    y: np.ndarray
    goal_x: np.ndarray
    goal_y: np.ndarray
    error: np.ndarray
    leader_changes: list[tuple[int, int]] = field(default_factory=list)  # (frame, new leader)
    faults: list[tuple[int, int]] = field(default_factory=list)  # (frame, node) of `simulate failure`
    recoveries: list[tuple[int, int]] = field(default_factory=list)  # (frame, node) of `simulate recovery`
    links: dict[str, list[int]] = field(default_factory=dict)  # the frames link_marks.py draws, by kind
    views: dict[int, NodeView] = field(default_factory=dict)  # each node's own positions.csv
    title: str = ""
    theta: np.ndarray | None = None  # the unicycles' headings (cluster/record/model_state.py), else None

    def column(self, agent: int) -> int | None:
        return self.agents.index(agent) if agent in self.agents else None

    def row(self, frame: int) -> int:
        """The row of `frame`, or of the nearest frame the run has."""
        return int(np.clip(np.searchsorted(self.frames, frame), 0, len(self.frames) - 1))


def load(run: RunDir) -> PlotData:
    run = Run.of(run)
    traj = run.committed
    frames = np.array(sorted(traj.frames), dtype=np.int64)
    agents = sorted({a for rows in traj.frames.values() for a in rows})
    shape = (len(frames), len(agents))
    arrays = [np.full(shape, np.nan) for _ in VALUE_FIELDS]
    col = {a: c for c, a in enumerate(agents)}
    for r, frame in enumerate(frames):
        for agent, row in traj.frames[int(frame)].items():
            for array, value in zip(arrays, row.numbers):
                array[r, col[agent]] = value
    events = run.events
    marks = lambda kind: [(e.frame, e.node if e.node is not None else e.source)  # noqa: E731
                          for e in events if e.type == kind and e.frame is not None
                          and (e.node is not None or e.source is not None)]
    try:
        title = caption(run, traj)
    except Exception:  # a figure is still worth drawing without its caption
        title = run.path.name
    return PlotData(frames, agents, *arrays, leader_changes=marks("leader"), faults=marks("simulate failure"),
                    recoveries=marks("simulate recovery"), links=link_marks.frames(events), views=run.views,
                    title=title, theta=_headings(run, frames, col))


def _headings(run: Run, frames: np.ndarray, col: dict[int, int]) -> np.ndarray | None:
    cols, state = run.model_state
    if cols != ("theta",):
        return None
    theta = np.full((len(frames), len(col)), np.nan)
    row = {int(f): r for r, f in enumerate(frames)}
    for (frame, agent), (value,) in state.items():
        if frame in row and agent in col:
            try:
                theta[row[frame], col[agent]] = float(value)
            except ValueError:
                pass
    return theta


def scenario_name(run: RunDir) -> str | None:
    """The [scenario] name in the run's cluster.toml, if it ran one."""
    import tomllib

    try:
        with open(run.config_file, "rb") as f:
            return tomllib.load(f).get("scenario", {}).get("name")
    except (OSError, tomllib.TOMLDecodeError):
        return None


def caption(run: RunDir, traj) -> str:
    """"Scenario F: 3 agents, goal law, leader control" -- agents counted in the final formation."""
    s = run.settings()
    _, final = final_state(traj)
    members = sum(1 for v in final.values() if in_formation(v))
    name = scenario_name(run)
    head = f"Scenario {name}" if name else f"Run {run.path.name}"
    f = s.formation
    shape = shape_that_ran(f, Run.of(run).events).shape
    model = "" if f.dynamics == "single" else f", {DYNAMICS[f.dynamics]}"
    return (f"{head}: {members} agent{'s' if members != 1 else ''} in the formation ({shape}{model}), {f.law} law, "
            f"{f.control} control")


DYNAMICS = {"single": "single integrators", "double": "double integrators", "unicycle": "unicycles"}


def colour(agent: int) -> str:
    return f"C{agent % 10}"


# --- the panels ----------------------------------------------------------------------


def final_positions(data: PlotData, ax, node_views: bool = False) -> None:
    """(a) Agents' final positions (dots) and goals (red ×); with node_views,
    every node's first and last view of every agent as circles."""
    last_goals = _last_goals(data)
    if len(last_goals):  # beneath the agents, and larger: a converged agent sits in its cross
        ax.plot(last_goals[:, 0], last_goals[:, 1], "x", color="red", markersize=16, mew=1.5, alpha=0.7,
                label="goal", zorder=2)
    for c, agent in enumerate(data.agents):
        r = _last_finite(data.x[:, c])
        if r is not None:
            ax.plot(data.x[r, c], data.y[r, c], "o", color=colour(agent), markersize=7, label=f"agent {agent}",
                    markeredgecolor="white", markeredgewidth=0.8, zorder=4)
    if data.theta is not None:
        _arrows(data, ax)
    if node_views:
        _node_circles(data, ax)
    ax.set_title("(a) Final positions")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    _square(ax)
    ax.grid(True, alpha=0.3)
    _legend(ax, data)


def trajectories(data: PlotData, ax) -> None:
    """(b) Each agent's path from its start (▲) to its end (▼)."""
    for c, agent in enumerate(data.agents):
        x, y = data.x[:, c], data.y[:, c]
        ax.plot(x, y, "-", color=colour(agent), linewidth=1.2, label=f"agent {agent}")
        first, last = _first_finite(x), _last_finite(x)
        if first is not None:
            ax.plot(x[first], y[first], "^", color=colour(agent), markersize=8)
            ax.plot(x[last], y[last], "v", color=colour(agent), markersize=8)
    last_goals = _last_goals(data)
    if len(last_goals):  # the shape the agents ran to
        ax.plot(last_goals[:, 0], last_goals[:, 1], "x", color="red", markersize=10, mew=1.2, alpha=0.6,
                label="goal", zorder=2)
    ax.set_title("(b) Trajectories")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    _square(ax)
    ax.grid(True, alpha=0.3)
    _legend(ax, data, extra=[_proxy("^", "start"), _proxy("v", "end")])


def coordinates(data: PlotData, ax) -> None:
    """(c) x (solid) and y (dashed) of each agent over frames, with the marks."""
    for c, agent in enumerate(data.agents):
        ax.plot(data.frames, data.x[:, c], "-", color=colour(agent), label=f"agent {agent}")
        ax.plot(data.frames, data.y[:, c], "--", color=colour(agent))
    _marks(data, ax, data.x)
    link_marks.draw(data, ax)
    ax.set_title("(c) Positions over time (x solid, y dashed)")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("Position")
    ax.grid(True, alpha=0.3)
    _legend(ax, data, extra=_mark_proxies(data) + [Line2D([], [], color="grey", ls="-", label="x"),
                                                  Line2D([], [], color="grey", ls="--", label="y")], outside=True)


def errors(data: PlotData, ax) -> None:
    """(d) Each agent's error ‖x_i − g_i‖ over frames, with the marks."""
    for c, agent in enumerate(data.agents):
        ax.plot(data.frames, data.error[:, c], "-", color=colour(agent), label=f"agent {agent}")
    _marks(data, ax, data.error)
    link_marks.draw(data, ax)
    ax.set_title("(d) Position errors over time")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("Error ‖x_i − g_i‖")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    _legend(ax, data, extra=_mark_proxies(data), outside=True)


PANELS = {
    "final_positions": final_positions,
    "trajectories": trajectories,
    "positions": coordinates,
    "errors": errors,
}
"""File stem (figures/<stem>.png) -> the panel drawn into it."""


def draw_all(run: RunDir, node_views: bool = False, data: PlotData | None = None) -> list[Path]:
    """Each panel to figures/<stem>.png, all four to figures/overview.png,
    and the Raft timeline to figures/timeline.png (cluster/record/raft_timeline.py)."""
    data = load(run) if data is None else data
    # The Raft timeline first: a run that never got to a frame (no leader) is what it shows best.
    timeline = raft_timeline.draw(run)
    written = [timeline] if timeline is not None else []
    if not len(data.frames):
        log.warning("%s has no frames to plot", run.path)
        return written
    run.figures.mkdir(parents=True, exist_ok=True)
    for stem, panel in PANELS.items():
        fig = Figure(figsize=(6.4, 4.8), layout="constrained")
        ax = fig.add_subplot()
        _draw(panel, data, ax, node_views)
        written.append(_save(fig, run.figures / f"{stem}.png"))
    fig = Figure(figsize=(12.8, 9.6), layout="constrained")
    for ax, panel in zip(fig.subplots(2, 2).flat, PANELS.values()):
        _draw(panel, data, ax, node_views)
    if data.title:
        fig.suptitle(data.title)
    written.append(_save(fig, run.figures / "overview.png"))
    log.info("drew %d figures in %s", len(written), run.figures)
    return written


def _draw(panel, data: PlotData, ax, node_views: bool) -> None:
    if panel is final_positions:
        panel(data, ax, node_views=node_views)
    else:
        panel(data, ax)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    return path


# --- helpers -------------------------------------------------------------------------


def _marks(data: PlotData, ax, values: np.ndarray) -> None:
    """Leader changes (● in the new leader's colour), faults (×) and restarts
    (+) on the curve of the agent concerned; at the foot of the axes if that
    agent has no value at that frame."""
    foot = ax.get_xaxis_transform()  # x in data, y in axes fraction
    kinds = [(data.leader_changes, "o", None), (data.faults, "x", "black"), (data.recoveries, "P", "black")]
    for marks, marker, fixed in kinds:
        for frame, node in marks:
            c = data.column(node)
            value = values[data.row(frame), c] if c is not None else math.nan
            style = dict(marker=marker, color=fixed or colour(node), markersize=9, linestyle="none", zorder=5)
            if marker == "o":
                style.update(markeredgecolor="black", markeredgewidth=0.8)
            elif marker == "x":
                style.update(markeredgewidth=2)
            if math.isfinite(value):
                ax.plot([frame], [value], **style)
            else:
                ax.plot([frame], [0.02], transform=foot, clip_on=False, **style)


def _mark_proxies(data: PlotData) -> list:
    out = link_marks.proxies(data)
    if data.leader_changes:
        out.append(_proxy("o", "leader change", colour="white", mec="black"))
    if data.faults:
        out.append(_proxy("x", "fault", mew=2))
    if data.recoveries:
        out.append(_proxy("P", "restart"))
    return out


def _proxy(marker: str, label: str, colour: str = "black", **kw) -> Line2D:
    return Line2D([], [], marker=marker, color=colour, linestyle="none", label=label, **kw)


MIN_SPAN = 1.0
"""The least extent of either axis of panels (a) and (b), in the run's units."""


def _square(ax) -> None:
    """One unit of x as long as one of y (a square looks square), the box
    keeping its shape: the limits widen instead, so goals on a line (two
    agents, a line formation) leave a readable frame, not a sliver; and
    neither axis spans less than MIN_SPAN (a lone agent at its goal)."""
    ax.margins(0.12)
    ax.autoscale_view()
    for get, put in ((ax.get_xlim, ax.set_xlim), (ax.get_ylim, ax.set_ylim)):
        lo, hi = get()
        if hi - lo < MIN_SPAN:
            mid = (lo + hi) / 2
            put(mid - MIN_SPAN / 2, mid + MIN_SPAN / 2)
    ax.set_aspect("equal", adjustable="datalim")


def _arrows(data: PlotData, ax) -> None:
    """Each unicycle's heading at its last position, an arrow of a fifth of the frame."""
    xs, ys, us, vs = [], [], [], []
    for c, _ in enumerate(data.agents):
        r = _last_finite(data.x[:, c])
        if r is None or not np.isfinite(data.theta[r, c]):
            continue
        xs.append(data.x[r, c])
        ys.append(data.y[r, c])
        us.append(math.cos(data.theta[r, c]))
        vs.append(math.sin(data.theta[r, c]))
    if xs:
        ax.quiver(xs, ys, us, vs, angles="xy", scale_units="inches", scale=3.0, width=0.006, color="black",
                  zorder=5, label="heading")


def _legend(ax, data: PlotData, extra: list | None = None, outside: bool = False) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if len(data.agents) > LEGEND_AGENTS:
        pairs = [(h, lab) for h, lab in zip(handles, labels) if not lab.startswith("agent ")]
        handles, labels = [h for h, _ in pairs], [lab for _, lab in pairs]
    for h in extra or []:
        handles.append(h)
        labels.append(h.get_label())
    if not handles:
        return
    if outside:  # right of the axes: over time, curves fill every corner
        ax.legend(handles, labels, fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, framealpha=0.8)
    else:
        ax.legend(handles, labels, fontsize="small", loc="best", ncol=2 if len(handles) > 6 else 1, framealpha=0.8)


def _node_circles(data: PlotData, ax) -> None:
    nodes = sorted(data.views)
    for k, node in enumerate(nodes):
        view = data.views[node]
        if not view.frames:
            continue
        size = 10 + 5 * k
        for frame, alpha in ((min(view.frames), 0.45), (max(view.frames), 1.0)):
            for agent, row in view.frames[frame].items():
                x, y = row.number("x"), row.number("y")
                ax.plot(x, y, "o", markersize=size, markerfacecolor="none", markeredgecolor=colour(agent),
                        alpha=alpha, zorder=2)
    if nodes:
        ax.plot([], [], "o", markerfacecolor="none", markeredgecolor="grey",
                label=f"each node's view ({len(nodes)} nodes; faint: start)")


def _last_goals(data: PlotData) -> np.ndarray:
    if not len(data.frames):
        return np.empty((0, 2))
    g = np.column_stack([data.goal_x[-1], data.goal_y[-1]])
    return g[np.isfinite(g).all(axis=1)]


def _first_finite(values: np.ndarray) -> int | None:
    idx = np.flatnonzero(np.isfinite(values))
    return int(idx[0]) if len(idx) else None


def _last_finite(values: np.ndarray) -> int | None:
    idx = np.flatnonzero(np.isfinite(values))
    return int(idx[-1]) if len(idx) else None
