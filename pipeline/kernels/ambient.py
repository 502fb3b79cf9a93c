"""The other trees' cover of the sky at points of a tree (the blend mode's
neighbour sky; numba, no pxr).

A baked tile is lit as the tree stands alone: its dome light is the sky its
own density lets through, V_own(x) = sum_c w_c T_own(x, w_c) over the dome's
directions above the ground. In the forest every other tree on the way to
the sky dims it as well: V(x) = sum_c w_c T_own(x, w_c) T_others(x, w_c) G(x,
w_c), G 0 where a mesh is in the way. The blend mode scales a texel's dome
share by their ratio at the texel's point,

    cover(x) = V(x) / V_own(x),

read from a small grid over each instance's density box (impostor delegate,
_neighbour_sky). Both sums march the same densities along the same
directions, so the ratio is exact where the grid has its points; T_own
weighs the directions as the tree's own light does (a trunk under its crown
sees the sky sideways, where its neighbours stand).

The method in the project's words: docs/method.md, section 6a.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from . import NJIT_PARALLEL, NJIT_TILE, borrow
from .bvh import STACK, candidates, hit_buffer, ray_box
from .camera import intersect_meshes
from .grid import grid_ray
from .volume import march_density


COVER_CHUNK = 16        # points a task of neighbour_sky's parallel loop


@numba.njit(**NJIT_TILE)
def _cover_chunk(chunk, own, points, dirs, weights, dt, grids, bvh, tris, out, taken):
    """Points chunk * COVER_CHUNK ... of neighbour_sky (which see): its loop body,
    a function of its own (kernels/__init__ NJIT_TILE)."""
    own, points, dirs, weights, grids = borrow(own), borrow(points), borrow(dirs), borrow(weights), borrow(grids)
    bvh, tris, out, taken = borrow(bvh), borrow(tris), borrow(out), borrow(taken)
    density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off, occ_dims, \
        inst_proto, w2l = grids
    hits = hit_buffer(bvh)
    stack = np.empty(STACK, np.int32)
    for q in range(chunk * COVER_CHUNK, min((chunk + 1) * COVER_CHUNK, points.shape[0])):
        ox, oy, oz = points[q, 0], points[q, 1], points[q, 2]
        num, den = 0.0, 0.0
        m = w2l[own[q]]
        for c in range(dirs.shape[0]):
            dx, dy, dz = dirs[c, 0], dirs[c, 1], dirs[c, 2]
            if m[2, 0] * dx + m[2, 1] * dy + m[2, 2] * dz <= 0.0:
                continue        # below the tree's own ground plane: the bake's ground hides it too
            count = candidates(ox, oy, oz, dx, dy, dz, 0.0, 1e30, bvh, hits, stack)
            tau_own, tau_other = 0.0, 0.0
            for h in range(count):
                inst = hits[h]
                p = inst_proto[inst]
                gx0, gy0, gz0, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz,
                                                              dx, dy, dz)
                bx = proto_box[p]
                t0, t1 = ray_box(gx0, gy0, gz0, gdx, gdy, gdz, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5], 0.0, 1e30)
                if t0 >= t1:
                    continue
                mine = inst == own[q]
                d_tau, ns = march_density(density, proto_off[p], proto_dims[p, 0], proto_dims[p, 1],
                                          proto_dims[p, 2], gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, True, occ,
                                          occ_off[p], occ_dims[p, 1], occ_dims[p, 2], gamma[p] * dlen,
                                          tau_own if mine else tau_other)
                taken[chunk] += ns
                if mine:
                    tau_own += d_tau
                else:
                    tau_other += d_tau
            a = weights[c] * math.exp(-tau_own)
            den += a
            _, hit = intersect_meshes(ox, oy, oz, dx, dy, dz, 1e-4, 1e30, tris)
            if hit < 0:
                num += a * math.exp(-tau_other)
        out[q] = num / den if den > 1e-12 else 1.0


@numba.njit(**NJIT_PARALLEL)
def neighbour_sky(own, points, dirs, weights, dt, grids, bvh, tris, out):
    """out[q] = cover of world point points[q] of instance own[q] (see the
    module): the ratio of its dome light in the forest to its dome light
    alone, over the directions dirs (unit rows, world) above the tree's own
    ground plane (local z up: the plane the bake stands it on), weighted by
    weights (the dome's radiance there; uniform for a constant dome). 1 where the tree
    alone lets no light through (no share to scale). dt: the march step
    (kernels/volume.march_density; 0 exact). Returns the density samples taken."""
    n = (points.shape[0] + COVER_CHUNK - 1) // COVER_CHUNK
    taken = np.zeros(n, np.int64)
    for c in prange(n):
        _cover_chunk(np.int64(c), own, points, dirs, weights, dt, grids, bvh, tris, out, taken)
    return taken.sum()
