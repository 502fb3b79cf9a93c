"""Ray-tracing kernels of the impostor renderer (paper 3.3).

Billboards and shadow cards are parallelograms centre + s * right + t * up,
s, t in [-1, 1]; textures are flat float32 arrays, interleaved, `channels` a
texel, row 0 at the top (image convention). Billboard texels carry
premultiplied colour, opacity and depth Z in units of the billboard's
half-width (positive away from the camera): a texel's point lies Z * half-width
behind the quad along its normal, so trees that interpenetrate composite by
depth without a joint bake. Distances are world units.

The method in the project's words: docs/method.md, section 5.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np
from numba import prange

from . import NJIT, NJIT_INLINE, NJIT_PARALLEL, NJIT_TILE, borrow, keep
from .bvh import STACK, candidates, hit_buffer
from .camera import (
    intersect_meshes,
    tile_count,
    toward_patch,
)
from .deep import deep_add
from .shadowmap import lookup_map, sky_map_value
from .texture import lerp2, sample, texel
from .trace import trace_tile

# The impostor kernels' arguments, grouped (numba passes a named tuple as one value):
# quads (billboards or cards): centre + s right + t up, s, t in [-1, 1], their normal,
# texture rectangle (u0, v0, u1, v1), texture and instance
Quads = namedtuple("Quads", "centre right up normal rect tex instance")
# textures: flat float32 data, each from off[k], width x height texels of channels values
Textures = namedtuple("Textures", "data off width height channels")
# what lies under the trees: the meshes (shadow_tris: those that can shadow a surface) and
# their albedo. The trees' deep shadow map from the sun and the surfaces' sky maps stay
# arguments of their own: a parallel loop cannot take a tuple nested in a tuple.
Ground = namedtuple("Ground", "tris shadow_tris tri_mesh mesh_color")


@numba.njit(**NJIT_INLINE)
def quad_hit(ox, oy, oz, dx, dy, dz, q, centre, right, up, normal):
    """(t, s, u) of the ray against quad q; t < 0 when missed."""
    dn = dx * normal[q, 0] + dy * normal[q, 1] + dz * normal[q, 2]
    if abs(dn) < 1e-12:
        return -1.0, 0.0, 0.0
    t = ((centre[q, 0] - ox) * normal[q, 0] + (centre[q, 1] - oy) * normal[q, 1]
         + (centre[q, 2] - oz) * normal[q, 2]) / dn
    if t <= 0.0:
        return -1.0, 0.0, 0.0
    px, py, pz = ox + t * dx - centre[q, 0], oy + t * dy - centre[q, 1], oz + t * dz - centre[q, 2]
    rr = right[q, 0] ** 2 + right[q, 1] ** 2 + right[q, 2] ** 2
    uu = up[q, 0] ** 2 + up[q, 1] ** 2 + up[q, 2] ** 2
    if rr <= 0.0 or uu <= 0.0:
        return -1.0, 0.0, 0.0
    s = (px * right[q, 0] + py * right[q, 1] + pz * right[q, 2]) / rr
    u = (px * up[q, 0] + py * up[q, 1] + pz * up[q, 2]) / uu
    if s < -1.0 or s > 1.0 or u < -1.0 or u > 1.0:
        return -1.0, 0.0, 0.0
    return t, s, u


@numba.njit(**NJIT)
def card_transmittance(ox, oy, oz, dx, dy, dz, skip_instance, cards, textures, tree, hits, stack):
    """Product of (1 - card opacity) over the shadow cards (Quads, in the BVH
    tree) the ray crosses: the exact walk over the cards, the reference the deep
    shadow maps the renderer reads (shadowmap.py) are tested against."""
    centre, right, up, normal, rect, tex_id, instance = cards
    tex, tex_off, tex_w, tex_h, tex_ch = textures
    n = candidates(ox, oy, oz, dx, dy, dz, 0.0, 1e30, tree, hits, stack)
    T = 1.0
    for h in range(n):
        q = hits[h]
        if instance[q] == skip_instance:
            continue
        t, s, u = quad_hit(ox, oy, oz, dx, dy, dz, q, centre, right, up, normal)
        if t <= 0.0:
            continue
        k = tex_id[q]
        a = sample(tex, tex_off[k], tex_w[k], tex_h[k], tex_ch[k], rect[q], s, u, 3 if tex_ch[k] == 5 else 0)
        T *= 1.0 - min(max(a, 0.0), 1.0)
    return T


@numba.njit(**NJIT_INLINE)
def local_light(px, py, pz, nx, ny, nz, surface, spots, tris):
    """The local lights' light at world point p, per colour (r, g, b): the sum
    over spots (scene/local_lights.ImpostorLights: patches, or lumps) of
    I(w_out) f / max(d^2, spots[i, 10]), f = max(n . w, 0) / pi on a surface
    (surface True, normal n) and 1 at a texel (the irradiance facing the
    light), 0 where a mesh of tris blocks the way; a patch's intensity towards
    w_out as camera.toward_patch reads it, for the volume's lights too."""
    r_, g_, b_ = 0.0, 0.0, 0.0
    for i in range(spots.shape[0]):
        wx, wy, wz, d2, dist, f = toward_patch(spots, i, px, py, pz)
        if d2 <= 1e-20:
            continue
        if surface:
            f *= max(nx * wx + ny * wy + nz * wz, 0.0) / math.pi
        if f <= 0.0:
            continue
        if tris.shape[0] > 0:
            th, hit = intersect_meshes(px, py, pz, wx, wy, wz, 1e-4, dist, tris)
            if hit >= 0:
                continue
        t = f / max(d2, spots[i, 10])
        r_ += spots[i, 7] * t
        g_ += spots[i, 8] * t
        b_ += spots[i, 9] * t
    return r_, g_, b_


@numba.njit(**NJIT_INLINE)
def ground_light(lit, sun_open, hx, hy, hz, px, py, pz, nx, ny, nz, tri, foot, T, row, col, sub):
    """The trees' part of a surface's light under impostors (trace.shade_surface's
    surface_light), both impostor kernels': the sun through the trees' shadow
    cards (a deep shadow map, shadowmap.py); the surface's cosine-weighted sky
    visibility (the tri_group, groups and values of shadowmap.sky_map_value),
    made once per forest from the volumes as the reference makes it; the local
    lights' patches (Lights.local_ground), shadowed by the meshes that can
    shadow a surface, not by the trees. lit: (sun_map, sky_map, local_ground,
    shadow_tris)."""
    sun_map, sky_map, local_ground, shadow_tris = lit
    t_sun = 0.0
    if sun_open:
        t_sun = lookup_map(px, py, pz, -1, sun_map)
    v_r, v_g, v_b = sky_map_value(px, py, pz, tri, foot, sky_map[0], sky_map[1], sky_map[2])
    l_r, l_g, l_b = 0.0, 0.0, 0.0
    if local_ground.shape[0] > 0:
        l_r, l_g, l_b = local_light(px, py, pz, nx, ny, nz, True, local_ground, shadow_tris)
    return t_sun, v_r, v_g, v_b, l_r, l_g, l_b, 0


@numba.njit(**NJIT_INLINE)
def _billboard_ray(scene, r, row, col, sub, ox, oy, oz, dx, dy, dz, cos_f, t_near, t_surf, tri):
    """The billboards along one camera ray of render_impostors (which see), in
    front of the surface at t_surf: trace.trace_tile's per-ray function."""
    depth_sort, billboards, bb_dscale, tree, textures, sun_map, film, scratch = scene
    bb_centre, bb_right, bb_up, bb_normal, bb_rect, bb_tex, bb_instance = billboards
    tex, tex_off, tex_w, tex_h, tex_ch = textures
    deep_cap, deep_s, deep_n = film.deep_cap, film.deep_s, film.deep_n
    hits, stack, layer_inst, layer_t, layer_key, layer_rgba, order = scratch
    n = candidates(ox, oy, oz, dx, dy, dz, t_near, t_surf, tree, hits, stack)
    nl = 0
    for h in range(n):
        q = hits[h]
        t, s, uu = quad_hit(ox, oy, oz, dx, dy, dz, q, bb_centre, bb_right, bb_up, bb_normal)
        if t <= 0.0:
            continue
        k = bb_tex[q]
        b, sx, sy, fx, fy = texel(tex_w[k], tex_h[k], 5, tex_off[k], bb_rect[q], s, uu)
        a = lerp2(tex, b + 3, sx, sy, fx, fy)
        if a <= 1e-6:
            continue
        z = lerp2(tex, b + 4, sx, sy, fx, fy)
        dn = -(dx * bb_normal[q, 0] + dy * bb_normal[q, 1] + dz * bb_normal[q, 2])
        tt = t + z * bb_dscale[q] / max(dn, 1e-3)
        if tt >= t_surf or tt < t_near:
            continue
        layer_t[nl] = tt
        layer_key[nl] = tt if depth_sort else t
        for c in range(3):
            layer_rgba[nl, c] = lerp2(tex, b + c, sx, sy, fx, fy)
        layer_rgba[nl, 3] = min(a, 1.0)
        layer_inst[nl] = bb_instance[q]
        nl += 1
    # insertion sort by key (few layers)
    for i in range(nl):
        order[i] = i
    for i in range(1, nl):
        j = i
        while j > 0 and layer_key[order[j - 1]] > layer_key[order[j]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1
    T = 1.0
    cr, cg, cb, za, zw = 0.0, 0.0, 0.0, 0.0, 0.0
    for i in range(nl):
        L = order[i]
        if T < 1e-5:
            break
        px, py, pz = ox + layer_t[L] * dx, oy + layer_t[L] * dy, oz + layer_t[L] * dz
        # other trees' shadows on this texel; its own is baked in
        ts = lookup_map(px, py, pz, layer_inst[L], sun_map)
        w = T * ts
        cr += w * layer_rgba[L, 0]
        cg += w * layer_rgba[L, 1]
        cb += w * layer_rgba[L, 2]
        if deep_cap > 0:
            zl = layer_t[L] * cos_f
            deep_add(deep_s, deep_n, r, col, deep_cap, zl, zl, ts * layer_rgba[L, 0], ts * layer_rgba[L, 1],
                     ts * layer_rgba[L, 2], layer_rgba[L, 3])
        za += T * layer_rgba[L, 3] * layer_t[L] * cos_f
        zw += T * layer_rgba[L, 3]
        T *= 1.0 - layer_rgba[L, 3]
    return T, cr, cg, cb, za, zw, 0.0, 0.0, 0.0, tri, 0, False


HIDDEN_T = 1e-5      # the impostor kernels' rays stop, and hide the surface, below this transmittance


@numba.njit(**NJIT_TILE)
def _impostor_tile(tile, camera, depth_sort, billboards, bb_dscale, tree, textures, ground, sun_map, sky_map, lights,
                   film):
    """Screen tile `tile` of render_impostors (its loop body, a function of its
    own: kernels/__init__ NJIT_TILE)."""
    camera, billboards, bb_dscale, tree, textures = (borrow(camera), borrow(billboards), borrow(bb_dscale), borrow(tree),
                                                     borrow(textures))
    ground, sun_map, sky_map, lights, film = borrow(ground), borrow(sun_map), borrow(sky_map), borrow(lights), borrow(film)
    hits = hit_buffer(tree)
    layers = hits.shape[0]        # a ray meets each billboard at most once
    own = (hits, np.empty(STACK, np.int32), np.empty(layers, np.int64), np.empty(layers), np.empty(layers),
           np.empty((layers, 4)), np.empty(layers, np.int64))
    trace_tile(tile, camera, 0, 1, HIDDEN_T, _billboard_ray,
               (depth_sort, billboards, bb_dscale, tree, textures, sun_map, film, borrow(own)), ground_light,
               (sun_map, sky_map, lights.local_ground, ground.shadow_tris), ground, lights, film,
               np.empty((0, 0, 3)))     # no dome share of the colour kept
    keep(own)          # the scratch arrays, read borrowed once a ray, held to here


@numba.njit(**NJIT_PARALLEL)
def render_impostors(camera, depth_sort, billboards, bb_dscale, tree, textures, ground, sun_map, sky_map, lights,
                     film):
    """Render billboards (Quads, in the BVH tree; bb_dscale: world units of a
    texel's depth Z) over the ground (Ground) and sky into the film's rgb
    (H, W, 3), alpha and depth. camera: camera.Camera; textures: Textures;
    lights: camera.Lights. sun_map: the deep shadow map of the shadow cards
    (facing the sun) for sun rays; sky_map: the surfaces' sky visibility
    (shadowmap.py).

    depth_sort=True composites every texel at its own depth (depth-aware);
    False sorts whole billboards by the distance of their quads (the plain
    back-to-front ordering, kept for comparison).
    """
    for tile in prange(tile_count(camera.height, camera.width)):
        _impostor_tile(np.int64(tile), camera, depth_sort, billboards, bb_dscale, tree, textures, ground, sun_map, sky_map,
                       lights, film)
