"""Polygon goals: vertex r of an n-gon at angle 2πr/n + π/n (SCENARIOS: common conventions)."""

import math

import numpy as np
import pytest

from rafting.formation.polygon import vertices


def test_triangle_vertices():
    assert np.allclose(vertices(3), [(0.5, 0.8660254), (-1.0, 0.0), (0.5, -0.8660254)], atol=1e-7)


def test_square_starts_at_45_degrees_and_runs_anticlockwise():
    h = math.sqrt(0.5)
    assert np.allclose(vertices(4), [(h, h), (-h, h), (-h, -h), (h, -h)], atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_regular_polygon_of_given_radius_about_the_centre(n):
    v = vertices(n, radius=2.5, center=(1.0, -3.0))
    assert np.allclose(np.linalg.norm(v - (1.0, -3.0), axis=1), 2.5)
    assert np.allclose(v.mean(axis=0), (1.0, -3.0) if n > 1 else (-1.5, -3.0))
    if n > 1:
        sides = np.linalg.norm(v - np.roll(v, -1, axis=0), axis=1)
        assert np.allclose(sides, 2 * 2.5 * math.sin(math.pi / n))
