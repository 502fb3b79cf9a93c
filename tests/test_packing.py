"""Packing: occupancy is conservative, light points cover every sample's corners."""
import numpy as np

from sylva.method import packing
from sylva.kernels.grid import BLOCK


def test_occupancy_sees_every_value_a_block_can_interpolate():
    rng = np.random.default_rng(2)
    d = np.zeros((13, 10, 9), np.float32)
    for idx in rng.integers(0, [13, 10, 9], (6, 3)):
        d[tuple(idx)] = 1.0
    occ = packing.occupancy(d)
    for i, j, k in np.ndindex(*occ.shape):
        points = d[i * BLOCK:(i + 1) * BLOCK + 1, j * BLOCK:(j + 1) * BLOCK + 1, k * BLOCK:(k + 1) * BLOCK + 1]
        assert (occ[i, j, k] > 0) == (points.max() > 0)


def test_needed_points_cover_the_corners_of_every_dense_cell():
    d = np.zeros((8, 8, 8), np.float32)
    d[3, 4, 5] = 2.0
    need = set(packing.needed_points(d).tolist())
    flat = lambda i, j, k: (i * 8 + j) * 8 + k  # noqa: E731
    for ci in (2, 3):
        for cj in (3, 4):
            for ck in (4, 5):                     # the 8 cells touching the dense point
                for a in (0, 1):
                    for b in (0, 1):
                        for c in (0, 1):
                            assert flat(ci + a, cj + b, ck + c) in need
    assert len(need) == 27


def _trilinear(d, p):
    i = np.minimum(np.floor(p).astype(int), np.asarray(d.shape) - 2)
    f = p - i
    out = 0.0
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                w = (f[0] if a else 1 - f[0]) * (f[1] if b else 1 - f[1]) * (f[2] if c else 1 - f[2])
                out += w * d[i[0] + a, i[1] + b, i[2] + c]
    return out


def test_support_box_bounds_every_non_zero_sample_and_no_more():
    rng = np.random.default_rng(5)
    d = np.zeros((16, 12, 10), np.float32)
    d[5:9, 3:7, 0:4] = rng.random((4, 4, 4)) + 0.1         # touches the grid's z = 0 face
    box = packing.support_box(d)
    np.testing.assert_array_equal(box, [4, 2, 0, 9, 7, 4])
    lo, hi = box[:3], box[3:]
    pts = rng.random((4000, 3)) * (np.asarray(d.shape) - 1)
    inside = np.all((pts > lo) & (pts < hi), axis=1)
    values = np.array([_trilinear(d, p) for p in pts])
    assert (values[~inside] == 0).all()                     # outside: exactly nothing to sample
    assert (values[inside] > 0).mean() > 0.3                 # inside: the tree, not a loose bound
    assert (packing.support_box(np.zeros((4, 4, 4))) == 0).all()   # empty: a point no ray overlaps
