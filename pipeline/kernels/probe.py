"""What a frame's camera rays can reach, found before the frame is rendered, so
the reference makes the per-voxel light of the trees it can see and the sky
map of the ground it can see, not of the whole forest (a forest of 16,384
trees seen from inside shows a few hundred).

Both kernels walk exactly the rays render_volume takes (camera_ray through the
same sub-pixel centres, the same clipping and mesh hits). What they report is a
superset of what the render reads:

- seen_instances marks every tree a ray enters before the trees in front of it
  have taken its transmittance below the render's cut-off: the optical depth
  counted in front of a tree is that of the trees the ray has wholly left
  before entering it (trees overlapping it count nothing), integrated exactly
  (march_density, which stops once a tree alone passes the cut-off), and the
  cut-off is raised by a wide margin (the render's midpoint sums differ from
  the exact integral by far less);
- surface_tiles marks the sky-map tiles around every ray's first mesh hit,
  hidden by trees or not.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from . import NJIT_INLINE, NJIT_PARALLEL, NJIT_TILE, borrow
from .bvh import STACK, candidates, hit_buffer, ray_box_rcp, reciprocal
from .camera import camera_ray, facing_normal, intersect_meshes, pixel_foot, surface_foot
from .grid import grid_ray
from .shadowmap import LEVEL_MARGIN, sky_level
from .volume import TAU_OPAQUE, march_density


def hidden_depth(min_transmittance: float) -> float:
    """Optical depth in front of a tree past which no camera sample reaches it:
    twice the render's cut-off depth -ln(min_transmittance) plus 4 (inf when
    the render never stops a ray)."""
    return 2.0 * -math.log(min_transmittance) + 4.0 if min_transmittance > 0 else math.inf


@numba.njit(**NJIT_TILE)
def _seen_row(row, camera, ss, skip, tau_hidden, tris, grids, bvh, have, seen, marched):
    """Row `row` of seen_instances (which see): its loop body, a function of its
    own (kernels/__init__ NJIT_TILE)."""
    camera, tris, grids, bvh = borrow(camera), borrow(tris), borrow(grids), borrow(bvh)
    have, seen, marched = borrow(have), borrow(seen), borrow(marched)
    cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height = camera
    density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off, occ_dims, \
        inst_proto, w2l = grids
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    hits = hit_buffer(bvh)
    stack = np.empty(STACK, np.int32)
    cap = hits.shape[0]
    h_inst = np.empty(cap, np.int32)
    h_t0 = np.empty(cap)
    h_t1 = np.empty(cap)
    h_tau = np.empty(cap)
    for colx in range(width):
        for sy in range(ss):
            for sx in range(ss):
                u = (colx + (sx + 0.5) / ss) / width
                v = (row + (sy + 0.5) / ss) / height
                ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, u, v)
                cos_f = dx * fwdx + dy * fwdy + dz * fwdz
                t_near, t_far = near / cos_f, far / cos_f
                t_surf, _ = intersect_meshes(ox, oy, oz, dx, dy, dz, t_near, t_far, tris)
                n = candidates(ox, oy, oz, dx, dy, dz, t_near, t_surf, bvh, hits, stack)
                missing = False
                for h in range(n):
                    if not have[hits[h]] and not seen[hits[h]]:
                        missing = True
                        break
                if not missing:
                    continue
                marched[row] += 1
                nh = 0
                for h in range(n):
                    inst = hits[h]
                    p = inst_proto[inst]
                    gx0, gy0, gz0, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing,
                                                                  ox, oy, oz, dx, dy, dz)
                    bx = proto_box[p]
                    t0, t1 = ray_box_rcp(gx0, gy0, gz0, reciprocal(gdx), reciprocal(gdy), reciprocal(gdz),
                                         bx[0], bx[1], bx[2], bx[3], bx[4], bx[5], t_near, t_surf)
                    if t0 >= t1:
                        continue
                    # insertion by entry
                    b = nh
                    while b > 0 and h_t0[b - 1] > t0:
                        h_inst[b], h_t0[b], h_t1[b] = h_inst[b - 1], h_t0[b - 1], h_t1[b - 1]
                        b -= 1
                    h_inst[b], h_t0[b], h_t1[b] = inst, t0, t1
                    nh += 1
                for h in range(nh):
                    h_tau[h] = -1.0                     # not marched yet
                for h in range(nh):
                    before = 0.0
                    for j in range(h):
                        if h_t1[j] <= h_t0[h]:
                            if h_tau[j] < 0.0:
                                inst = h_inst[j]
                                p = inst_proto[inst]
                                gx0, gy0, gz0, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing,
                                                                              ox, oy, oz, dx, dy, dz)
                                tau_j, _ = march_density(density, proto_off[p], proto_dims[p, 0],
                                                         proto_dims[p, 1], proto_dims[p, 2], gx0, gy0, gz0,
                                                         gdx, gdy, gdz, h_t0[j], h_t1[j], 0.0, skip, occ,
                                                         occ_off[p], occ_dims[p, 1], occ_dims[p, 2],
                                                         gamma[p] * dlen, TAU_OPAQUE - tau_hidden)
                                h_tau[j] = tau_j
                            before += h_tau[j]
                    if before > tau_hidden:
                        break
                    seen[h_inst[h]] = True


@numba.njit(**NJIT_PARALLEL)
def seen_instances(camera, ss, skip, tau_hidden, tris, grids, bvh, have, seen):
    """Set seen[i] for every tree instance i with have[i] False that a camera
    ray (ss x ss a pixel) can sample (see the module's note); rays whose trees
    all have have[] set cost one BVH query. Returns the rays that marched."""
    height = camera.height
    marched = np.zeros(height, np.int64)
    for row in prange(height):
        _seen_row(np.int64(row), camera, ss, skip, tau_hidden, tris, grids, bvh, have, seen, marched)
    return marched.sum()



@numba.njit(**NJIT_INLINE)
def _mark_level(px, py, pz, row, g, tile_base, tile_nv, tile, need):
    """_mark_tile's marks in one level's grid (layout row g, row index row)."""
    if tile_base[row] < 0:
        return
    rx, ry, rz = px - g[0], py - g[1], pz - g[2]
    nu, nv = int(g[12]), int(g[13])
    u = min(max((rx * g[3] + ry * g[4] + rz * g[5] - g[9]) / g[11], 0.0), nu - 1.0)
    v = min(max((rx * g[6] + ry * g[7] + rz * g[8] - g[10]) / g[11], 0.0), nv - 1.0)
    i = min(int(u), max(nu - 2, 0))
    j = min(int(v), max(nv - 2, 0))
    a0, a1 = max(i - 1, 0) // tile, min(i + 2, nu - 1) // tile
    b0, b1 = max(j - 1, 0) // tile, min(j + 2, nv - 1) // tile
    for a in range(a0, a1 + 1):
        for b in range(b0, b1 + 1):
            need[tile_base[row] + a * tile_nv[row] + b] = True


@numba.njit(**NJIT_INLINE)
def _mark_tile(px, py, pz, tri, foot, tri_group, groups, tile_base, tile_nv, tile, need):
    """Mark the sky-map tiles a read at p on triangle tri for a pixel of foot
    world units touches (shadowmap.sky_map_value: the four texels around p and
    one more all round, in each level the read weighs, and in those a level
    off by LEVEL_MARGIN would) in need, flat: tile (a, b) of layout row r is
    tile_base[r] + a * tile_nv[r] + b; rows without tiles have tile_base -1."""
    if tri < 0:
        return
    gi = tri_group[tri]
    if gi < 0:
        return
    g = groups[gi]
    levels = max(int(g[15]), 1)
    lev = sky_level(g, foot)
    first = max(int(lev - LEVEL_MARGIN), 0)
    last = min(int(lev + LEVEL_MARGIN) + 1, levels - 1)
    for lv in range(first, last + 1):
        _mark_level(px, py, pz, gi + lv, groups[gi + lv], tile_base, tile_nv, tile, need)


@numba.njit(**NJIT_PARALLEL)
def mark_tiles(points, tri_of, foot, tri_group, groups, tile_base, tile_nv, tile, need):
    """_mark_tile for every point (points on triangles tri_of, -1: none; their
    pixels' footprints foot, world units, 0: the finest level)."""
    for q in prange(points.shape[0]):
        _mark_tile(points[q, 0], points[q, 1], points[q, 2], tri_of[q], foot[q], tri_group, groups, tile_base,
                   tile_nv, tile, need)


@numba.njit(**NJIT_PARALLEL)
def surface_tiles(camera, ss, tris, tri_group, groups, tile_base, tile_nv, tile, need):
    """mark_tiles at every camera ray's first mesh hit (ss x ss rays a pixel, the
    render kernels' rays, their pixels' footprints as trace.trace_tile gives
    them), without keeping the points: a frame's check of its ground tiles
    costs its rays alone."""
    cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height = camera
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    for row in prange(height):
        for colx in range(width):
            for sy in range(ss):
                for sx in range(ss):
                    u = (colx + (sx + 0.5) / ss) / width
                    v = (row + (sy + 0.5) / ss) / height
                    ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, u, v)
                    cos_f = dx * fwdx + dy * fwdy + dz * fwdz
                    t, tri = intersect_meshes(ox, oy, oz, dx, dy, dz, near / cos_f, far / cos_f, tris)
                    if tri < 0:
                        continue
                    nx, ny, nz = facing_normal(tris, tri, dx, dy, dz)
                    foot = surface_foot(pixel_foot(ortho, focal, h_ap, width, t, cos_f), nx, ny, nz, dx, dy, dz)
                    _mark_tile(ox + t * dx, oy + t * dy, oz + t * dz, tri, foot, tri_group, groups, tile_base,
                               tile_nv, tile, need)
