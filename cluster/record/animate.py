"""`rafting-cluster plot RUN --animate`: the formation moving, frame by frame.

figures/formation.gif (matplotlib's animation with its Pillow writer; an
.mp4 as well where ffmpeg is installed): each agent a dot in its colour
with a fading trail, its goal a faint red ×, the leader ringed in black,
and in the top-left corner the frame, the term and the leader.  Kills,
pauses, restarts, joins and leaves are written at the bottom from the frame
they happen at (for a second of the film), and an agent whose process is
down is drawn hollow.  Frames are the replicated frame counter, so an
election shows no gap: the film stands still only where the trajectory did.

To keep the file small a long run is sampled (at most MAX_FRAMES pictures)
but the frames of events are always among them.
"""

from __future__ import annotations

import logging
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cluster.record import plots
from cluster.record.run import Run
from cluster.rundir import RunDir
from rafting.records import Event

log = logging.getLogger(__name__)

MAX_FRAMES = 120
"""Pictures in the film at most (a 3-agent, 120-frame run is about 0.5 MB)."""
FPS = 10
TRAIL = 15
"""Frames of trail behind each agent."""
BANNER = 12
"""Frames an event stays written at the bottom."""

WORDS = {"simulate failure": "down", "simulate recovery": "back", "join": "joins", "leave": "leaves"}


@dataclass(frozen=True)
class Happening:
    frame: int
    node: int
    what: str  # a phrase: "node 1 down (SIGKILL)"
    down: bool | None  # True: its process is down from here on, False: back up, None: no change


def happenings(events: list[Event]) -> list[Happening]:
    out = []
    for e in events:
        if e.type in WORDS and e.frame is not None and e.node is not None:
            detail = f" ({e.detail})" if e.type == "simulate failure" and e.detail else ""
            down = {"simulate failure": True, "simulate recovery": False, "leave": True}.get(e.type)
            out.append(Happening(e.frame, e.node, f"node {e.node} {WORDS[e.type]}{detail}", down))
    return out


def leadership(events: list[Event]) -> list[tuple[int, int, int]]:
    """(frame, term, leader) at each `leader` row, in order."""
    return [(e.frame, e.term, e.node if e.node is not None else e.source) for e in events
            if e.type == "leader" and e.frame is not None and e.term is not None]


def picks(frames: np.ndarray, must: set[int], limit: int | None = None) -> list[int]:
    """Row indexes to draw: evenly spaced, at most `limit` (MAX_FRAMES) of
    them, plus always the first, the last and those of the frames in `must`."""
    limit = limit or MAX_FRAMES
    n = len(frames)
    step = max(1, math.ceil(n / limit))
    rows = set(range(0, n, step)) | {n - 1}
    rows |= {int(np.searchsorted(frames, f)) for f in must if frames[0] <= f <= frames[-1]}
    return sorted(r for r in rows if 0 <= r < n)


def write(run: RunDir, data: plots.PlotData | None = None) -> list[Path]:
    """figures/formation.gif (and .mp4 where ffmpeg exists); the paths written."""
    run = Run.of(run)
    data = plots.load(run) if data is None else data
    if not len(data.frames):
        return []
    events = run.events
    marks = happenings(events)
    leaders = leadership(events)
    rows = picks(data.frames, {h.frame for h in marks} | {f for f, _, _ in leaders})

    fig = Figure(figsize=(4.8, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    xs = np.concatenate([data.x[np.isfinite(data.x)], data.goal_x[np.isfinite(data.goal_x)]])
    ys = np.concatenate([data.y[np.isfinite(data.y)], data.goal_y[np.isfinite(data.goal_y)]])
    half = max(np.ptp(xs), np.ptp(ys)) / 2 * 1.15 + 0.1
    cx, cy = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    ax.set_title(plots.caption(run, run.committed) if run.config_file.exists() else run.path.name,
                 fontsize="small")
    goals = ax.plot([], [], "x", color="red", markersize=12, mew=1.2, alpha=0.5, zorder=2)[0]
    trails = [ax.plot([], [], "-", color=plots.colour(a), lw=1, alpha=0.5, zorder=3)[0] for a in data.agents]
    dots = [ax.plot([], [], "o", color=plots.colour(a), markersize=8, zorder=4)[0] for a in data.agents]
    ring = ax.plot([], [], "o", markersize=16, markerfacecolor="none", markeredgecolor="black", mew=1.8,
                   zorder=5)[0]
    corner = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", family="monospace",
                     fontsize="small", bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))
    banner = ax.text(0.02, 0.02, "", transform=ax.transAxes, va="bottom", ha="left", fontsize="small",
                     color="darkred", bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))

    def draw(i: int):
        r = rows[i]
        frame = int(data.frames[r])
        term, leader = next(((t, n) for f, t, n in reversed(leaders) if f <= frame), (None, None))
        down: set[int] = set()
        for h in marks:  # in time order: the last word on each node counts
            if h.frame <= frame and h.down is not None:
                (down.add if h.down else down.discard)(h.node)
        g = np.column_stack([data.goal_x[r], data.goal_y[r]])
        g = g[np.isfinite(g).all(axis=1)]
        goals.set_data(g[:, 0], g[:, 1])
        for c, agent in enumerate(data.agents):
            lo = max(0, r - TRAIL)
            trails[c].set_data(data.x[lo:r + 1, c], data.y[lo:r + 1, c])
            dots[c].set_data(data.x[r:r + 1, c], data.y[r:r + 1, c])
            dots[c].set_markerfacecolor("none" if agent in down else plots.colour(agent))
        lc = data.column(leader) if leader is not None else None
        ring.set_data(data.x[r:r + 1, lc] if lc is not None else [], data.y[r:r + 1, lc] if lc is not None else [])
        corner.set_text(f"frame {frame:>4}\nterm  {'-' if term is None else term:>4}\n"
                        f"leader {'-' if leader is None else leader:>3}")
        recent = [h for h in marks if 0 <= frame - h.frame < BANNER]
        banner.set_text("\n".join(f"frame {h.frame}: {h.what}" for h in recent[-3:]))
        return [goals, ring, corner, banner, *trails, *dots]

    anim = FuncAnimation(fig, draw, frames=len(rows), interval=1000 / FPS, blit=False)
    run.figures.mkdir(parents=True, exist_ok=True)
    gif = run.figures / "formation.gif"
    anim.save(gif, writer=PillowWriter(fps=FPS), dpi=72)
    written = [gif]
    if shutil.which("ffmpeg"):
        mp4 = run.figures / "formation.mp4"
        try:
            anim.save(mp4, writer=FFMpegWriter(fps=FPS), dpi=100)
            written.append(mp4)
        except Exception as exc:  # the GIF is what was asked for; the mp4 is a bonus
            log.warning("writing %s failed: %s", mp4, exc)
    log.info("wrote %s", ", ".join(map(str, written)))
    return written
