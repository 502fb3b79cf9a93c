"""kernels.borrow: the parallel kernels' tile functions take their arrays through
it (no reference counts). What they read and write through a borrowed array must
be the caller's array, for arrays alone and inside plain and named tuples, nested,
in a plain function and in a tile function called from a prange loop; checked
against the same arithmetic in numpy."""
from collections import namedtuple

import numba
import numpy as np
from numba import prange

from sylva.kernels import NJIT_TILE, borrow, keep

Pair = namedtuple("Pair", "rows scale")


@numba.njit(cache=False)
def _touch(value):
    a, (b, s), pair = borrow(value)
    a[1, 2] = s                     # a write through the borrowed view
    b[:] += 1.0
    pair.rows[0, :] = pair.scale * a[1, :]
    return a.sum() + b.sum() + pair.rows.sum()


def test_a_borrowed_array_is_the_callers_array():
    a = np.arange(12.0).reshape(3, 4)
    b = np.ones(5, np.float32)
    rows = np.zeros((2, 4))
    got = _touch((a, (b, 7.5), Pair(rows, 2.0)))
    want_a = np.arange(12.0).reshape(3, 4)
    want_a[1, 2] = 7.5
    want_rows = np.zeros((2, 4))
    want_rows[0] = 2.0 * want_a[1]
    np.testing.assert_array_equal(a, want_a)
    np.testing.assert_array_equal(b, np.full(5, 2.0, np.float32))
    np.testing.assert_array_equal(rows, want_rows)
    assert got == want_a.sum() + 10.0 + want_rows.sum()


@numba.njit(cache=False)
def _strided(view):
    v = borrow(view)
    return v.sum(), v.shape[0], v.shape[1], v[2, 1]


def test_a_borrowed_view_keeps_its_shape_and_strides():
    base = np.arange(60.0).reshape(6, 10)
    view = base[::2, 1::3]          # not contiguous: strides differ from the shape's
    s, n0, n1, v21 = _strided(view)
    assert (n0, n1) == view.shape and s == view.sum() and v21 == view[2, 1]


@numba.njit(**dict(NJIT_TILE, cache=False))
def _row(r, data, out):
    data, out = borrow(data), borrow(out)
    acc = 0.0
    for c in range(data.shape[1]):
        acc += data[r, c] * (c + 1)
    out[r] = acc


@numba.njit(parallel=True, cache=False)
def _rows(data, out):
    for r in prange(data.shape[0]):
        _row(np.int64(r), data, out)


def test_tile_functions_with_borrowed_arrays_in_a_parallel_loop():
    rng = np.random.default_rng(3)
    data = rng.random((257, 33))
    out = np.zeros(257)
    for _ in range(3):              # repeated calls: nothing is freed or counted twice
        _rows(data, out)
    np.testing.assert_allclose(out, data @ np.arange(1.0, 34.0), rtol=1e-12)



@numba.njit(**dict(NJIT_TILE, cache=False))
def _scratch_sums(n, rounds):
    """A tile's own scratch handed on borrowed and held by keep: every round
    fills it, allocates and drops other arrays, then reads it back through
    the borrowed view."""
    total = 0.0
    for k in range(rounds):
        own = (np.empty(n), np.empty(n, np.int64))
        scratch = borrow(own)
        for i in range(n):
            scratch[0][i] = i + k
            scratch[1][i] = 2 * i
        for _ in range(4):               # churn the allocator while only the view is read
            junk = np.full(n, -1.0)
            total += junk[0]
        for i in range(n):
            total += scratch[0][i] + scratch[1][i]
        keep(own)
    return total


def test_a_tiles_scratch_read_borrowed_is_held_by_keep():
    n, rounds = 1000, 50
    want = sum(sum(i + k + 2 * i for i in range(n)) - 4.0 for k in range(rounds))
    assert _scratch_sums(n, rounds) == want
