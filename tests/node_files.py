"""Reading what the nodes of a test's cluster wrote (nodes/<id>/applied.csv,
positions.csv, events.csv), and the properties every run must show: the
same entries applied in the same order on every node (state-machine
safety, §5.4.3), contiguous frames, one leader per term, and fault-free
frames equal to the in-process numpy reference bit for bit.  For clusters
of processes (tests/e2e) and in-process ones (tests/inprocess) alike."""

from __future__ import annotations

from collections import defaultdict

from cluster.testbed.base import Testbed
from rafting.formation import initial_positions
from rafting.formation.reference import integrate

FAST = {"dt": 0.05}  # frames twice as often as the default; k·dt stays small


def applied_entries(c: Testbed, node: int) -> dict[int, tuple[str, str, str]]:
    """index -> (term, kind, digest), asserting none is missing and none
    appears twice -- but after a restart row (rafting/records), where the
    node writes what it applies again, which must be what it applied before."""
    out: dict[int, tuple[str, str, str]] = {}
    expected = 1
    for r in c.rows(node, "applied.csv"):
        index, row = int(r["index"]), (r["term"], r["kind"], r["digest"])
        if r["kind"] == "restart":
            expected = index + 1
            continue
        assert index == expected, f"node {node}: applied.csv has index {index} where {expected} was due"
        assert out.setdefault(index, row) == row, \
            f"node {node} applied {row} at {index} after a restart, {out[index]} before"
        expected += 1
    assert sorted(out) == list(range(1, len(out) + 1)), f"node {node}: applied.csv indexes are not 1, 2, ..."
    return out


def frames_of(c: Testbed, node: int) -> tuple[list[int], dict[int, list[tuple[float, float]]]]:
    """The frames of positions.csv in file order (one per frame, however many
    agents) and each frame's positions, agent by agent, as parsed floats."""
    order: list[int] = []
    positions: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for r in c.rows(node, "positions.csv"):
        f = int(r["frame"])
        if not order or order[-1] != f:
            order.append(f)
        positions[f].append((int(r["agent"]), float(r["x"]), float(r["y"])))
    return order, {f: [(x, y) for _, x, y in sorted(rows)] for f, rows in positions.items()}


def assert_contiguous(frames: list[int], node: int) -> None:
    assert frames, f"node {node} wrote no frames"
    assert frames == list(range(frames[0], frames[0] + len(frames))), \
        f"node {node}: frames not contiguous: {[(a, b) for a, b in zip(frames, frames[1:]) if b != a + 1][:5]}"


def assert_logs_agree(c: Testbed, nodes: list[int]) -> dict[int, tuple[str, str, str]]:
    """Same index -> same term, kind and digest on every node; returns the union."""
    union: dict[int, tuple[str, str, str]] = {}
    for n in nodes:
        for index, row in applied_entries(c, n).items():
            assert union.setdefault(index, row) == row, f"node {n} applied {row} at {index}, another {union[index]}"
    return union


def assert_matches_reference(c: Testbed, positions: dict[int, list[tuple[float, float]]]) -> None:
    form = c.settings.formation
    last = max(positions)
    ref = integrate(form, initial_positions(form, c.ids), last)
    for f, rows in positions.items():
        expected = [(float(x), float(y)) for x, y in ref[f]]
        assert rows == expected, f"frame {f}: {rows} != reference {expected}"


def leaders_by_term(c: Testbed, nodes: list[int]) -> dict[int, set[int]]:
    out: dict[int, set[int]] = defaultdict(set)
    for n in nodes:
        for r in c.rows(n, "events.csv"):
            if r["type"] == "leader":
                out[int(r["term"])].add(int(r["node"]))
    return out


def frame_of(c: Testbed, node: int) -> int:
    return c.status(node)["frame"]
