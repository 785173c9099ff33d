"""What the figures draw of the links (cluster/record/plots.py panels (c)
and (d)): each change of the links (the supervisor's `links` rows) as a
dotted vertical line, and the frames at which nodes found a peer out of
radio range (back in range) as red (green) ticks at the foot of the axes,
at the frame the node that saw it had applied."""

from __future__ import annotations

from matplotlib.lines import Line2D

LINE = dict(color="grey", linestyle=":", linewidth=1.5)
TICKS = (("out of range", "tab:red", 0.0, "out of range"), ("in range", "tab:green", 0.04, "in range again"))


def frames(events) -> dict[str, list[int]]:
    """The frames to mark, by kind: "links" (the supervisor's rows: no
    source), "out of range" and "in range" (the nodes')."""
    def at(kind: str, supervisor: bool = False) -> list[int]:
        return sorted({e.frame for e in events if e.type == kind and e.frame is not None
                       and (not supervisor or e.source is None)})
    return {"links": at("links", supervisor=True), "out of range": at("out of range"), "in range": at("in range")}


def draw(data, ax) -> None:
    """`data`: a PlotData (its `links` frames)."""
    for frame in data.links.get("links", ()):
        ax.axvline(frame, zorder=1, **LINE)
    foot = ax.get_xaxis_transform()
    for name, tint, low, _ in TICKS:
        frames = data.links.get(name)
        if frames:
            ax.plot(frames, [low + 0.02] * len(frames), "|", color=tint, markersize=10, markeredgewidth=2,
                    transform=foot, clip_on=False, zorder=5)


def proxies(data) -> list[Line2D]:
    """The legend's entries for what `draw` drew."""
    out = [Line2D([], [], label="links changed", **LINE)] if data.links.get("links") else []
    return out + [Line2D([], [], marker="|", color=tint, linestyle="none", label=label, mew=2)
                  for name, tint, _, label in TICKS if data.links.get(name)]
