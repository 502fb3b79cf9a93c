"""A bounding-volume hierarchy over axis-aligned boxes (world units), built in
numpy and traversed in numba. Used for tree instances: the cost of a ray grows
with the boxes it can hit, not with every tree in the forest."""
from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from . import NJIT_INLINE

LEAF_SIZE = 2
STACK = 64             # traversal stack: a median-split tree of n boxes is about log2(n) deep

# the tree as kernels take it: inner nodes have count 0 and children left/right,
# leaves list items[start:start + count]
Bvh = namedtuple("Bvh", "node_lo node_hi left right start count items")


def build(lo: np.ndarray, hi: np.ndarray):
    """Boxes (n, 3) lo/hi -> Bvh. Median split on the widest axis of centres, so
    the depth is about log2(n / LEAF_SIZE); a deeper tree than the traversal
    stack holds is an error here, never nodes silently left out of a query."""
    n = len(lo)
    items = np.arange(n, dtype=np.int32)
    node_lo, node_hi, left, right, start, count = [], [], [], [], [], []

    def node(first, last):
        idx = len(node_lo)
        sel = items[first:last]
        node_lo.append(lo[sel].min(axis=0) if len(sel) else np.zeros(3))
        node_hi.append(hi[sel].max(axis=0) if len(sel) else np.zeros(3))
        left.append(-1), right.append(-1), start.append(first), count.append(last - first)
        if last - first > LEAF_SIZE:
            centres = 0.5 * (lo[sel] + hi[sel])
            axis = int(np.argmax(centres.max(axis=0) - centres.min(axis=0)))
            order = np.argsort(centres[:, axis], kind="stable")
            items[first:last] = sel[order]
            mid = (first + last) // 2
            count[idx] = 0
            left[idx] = node(first, mid)
            right[idx] = node(mid, last)
        return idx

    node(0, n)
    depth, level = 0, [0]
    while level:                  # breadth first: the stack holds at most depth + 1 nodes
        level = [c for nd in level for c in (left[nd], right[nd]) if c >= 0]
        depth += 1
    if depth + 1 > STACK:
        raise ValueError(f"bvh: {n} boxes make a tree {depth} deep; the traversal stack holds {STACK - 1}")
    return Bvh(np.asarray(node_lo, np.float64).reshape(-1, 3), np.asarray(node_hi, np.float64).reshape(-1, 3),
               np.asarray(left, np.int32), np.asarray(right, np.int32), np.asarray(start, np.int32),
               np.asarray(count, np.int32), items)


@numba.njit(**NJIT_INLINE)
def reciprocal(d):
    """1 / d, or 1e300 for a (near) zero component: the slab test below then
    still gives the right interval (huge and of one sign outside the slab)."""
    return 1.0 / d if abs(d) > 1e-300 else 1e300


@numba.njit(**NJIT_INLINE)
def ray_box_rcp(ox, oy, oz, ix, iy, iz, lox, loy, loz, hix, hiy, hiz, tmin, tmax):
    """Slab test of the ray o + t d against box [lo, hi], given the reciprocals
    of d's components (multiplications only: a BVH traversal tests dozens of
    boxes per ray); returns (t0, t1), t0 > t1 if missed."""
    ta, tb = (lox - ox) * ix, (hix - ox) * ix
    t0, t1 = max(tmin, min(ta, tb)), min(tmax, max(ta, tb))
    ta, tb = (loy - oy) * iy, (hiy - oy) * iy
    t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    ta, tb = (loz - oz) * iz, (hiz - oz) * iz
    return max(t0, min(ta, tb)), min(t1, max(ta, tb))


@numba.njit(**NJIT_INLINE)
def ray_box(ox, oy, oz, dx, dy, dz, lox, loy, loz, hix, hiy, hiz, tmin, tmax):
    """ray_box_rcp() given the direction itself."""
    return ray_box_rcp(ox, oy, oz, reciprocal(dx), reciprocal(dy), reciprocal(dz), lox, loy, loz, hix, hiy, hiz,
                       tmin, tmax)


@numba.njit(**NJIT_INLINE)
def candidates(ox, oy, oz, dx, dy, dz, tmin, tmax, bvh, out, stack):
    """Write into `out` the items whose box the ray meets in [tmin, tmax]; return how many.
    `out` holds every item (hit_buffer), `stack` is scratch space of STACK int32 (both
    allocated once per thread by the caller)."""
    node_lo, node_hi, left, right, start, count, items = bvh
    stack[0] = 0
    sp = 1
    found = 0
    ix, iy, iz = reciprocal(dx), reciprocal(dy), reciprocal(dz)
    while sp > 0:
        sp -= 1
        nd = stack[sp]
        t0, t1 = ray_box_rcp(ox, oy, oz, ix, iy, iz, node_lo[nd, 0], node_lo[nd, 1], node_lo[nd, 2],
                             node_hi[nd, 0], node_hi[nd, 1], node_hi[nd, 2], tmin, tmax)
        if t0 > t1:
            continue
        if count[nd] > 0:
            for q in range(start[nd], start[nd] + count[nd]):
                if found < out.shape[0]:
                    out[found] = items[q]
                    found += 1
        elif left[nd] >= 0:
            if sp + 2 <= STACK:
                stack[sp] = left[nd]
                stack[sp + 1] = right[nd]
                sp += 2
    return found


@numba.njit(**NJIT_INLINE)
def hit_buffer(bvh):
    """Scratch for candidates(): room for every item, so no query is ever cut short."""
    return np.empty(max(1, bvh.items.shape[0]), np.int32)
