"""Demand analysis pieces: direction angles, cells, the frustum, sun variants."""
import math

import numpy as np
import pytest

from sylva.method import demand
from sylva.scene import records


def test_direction_angles_and_cells():
    assert demand.direction_angles(np.array([1.0, 0, 0])) == pytest.approx((0.0, 0.0))
    assert demand.direction_angles(np.array([0, -1.0, 0])) == pytest.approx((270.0, 0.0))
    az, el = demand.direction_angles(np.array([0, 0, 2.0]))
    assert el == pytest.approx(90.0) and az == 0.0               # the pole: azimuth 0 by convention
    g = demand.Grid(30, 30)
    assert (g.n_az, g.n_el) == (12, 7)
    assert g.cell_of(359.9, 20.0)[:2] == (11, 3)
    assert g.cell_of(0.0, 90.0)[:2] == (0, 5)                    # the top row's cell, not past it
    assert g.cell_of(45.0, -90.0)[:2] == (1, 0)
    assert g.node_direction(13, 6) == (30.0, 90.0)               # azimuth wraps


def _camera(eye, target):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0, 0, 1.0], back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return records.Camera("/C", m, 35.0, 36.0, 24.0, 0.0, 0.0, 0.1, 1000.0, 640, 480)


def test_frustum_culls_behind_and_aside_but_keeps_edges():
    cam = _camera((0, -20, 0), (0, 0, 0))
    assert demand.sphere_visible(cam, np.array([0.0, 0, 0]), 1.0)
    assert not demand.sphere_visible(cam, np.array([0.0, -40, 0]), 1.0)      # behind
    half = 20 * 18 / 35                                                       # half width at the target
    assert demand.sphere_visible(cam, np.array([half + 0.9, 0, 0]), 1.0)   # overlaps the edge
    assert not demand.sphere_visible(cam, np.array([half + 3.0, 0, 0]), 1.0)


def test_sun_variants_cluster_within_the_tolerance():
    def sun(az):
        a = math.radians(az)
        return np.array([math.cos(a), math.sin(a), 0.5]) / math.hypot(1, 0.5)
    dirs = [sun(a) for a in (0.0, 0.3, 0.6, 5.0, 5.2, 12.0)]
    variants = demand.sun_variants(dirs, tolerance_deg=1.0)
    assert len(variants) == 3
