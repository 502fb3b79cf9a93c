"""Packing: occupancy is conservative, light points cover every sample's corners."""
import numpy as np

from sylva import packing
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
