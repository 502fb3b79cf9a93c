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

from . import NJIT, NJIT_INLINE, NJIT_PARALLEL, NJIT_TILE, borrow
from .bvh import STACK, candidates, hit_buffer
from .camera import (
    TILE,
    camera_ray,
    facing_normal,
    intersect_meshes,
    tile_count,
    tile_pixel,
    toward_patch,
)
from .deep import deep_add, deep_close
from .dome import latlong_rgb
from .shadowmap import lookup_map, sky_map_value
from .texture import lerp2, sample, texel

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
def shade_ground(ox, oy, oz, dx, dy, dz, t_surf, tri, ground, sun_map, sky_map, lights):
    """Radiance (r, g, b) of the surface a camera ray meets at t_surf (triangle
    tri): Lambert (albedo / pi) under the sun's irradiance through the trees'
    shadow cards (a deep shadow map, shadowmap.py) and the meshes, plus the
    dome's radiance times the surface's cosine-weighted sky visibility (sky_map:
    the tri_group, groups and values of shadowmap.sky_map_value); shadow_tris
    are the meshes that can shadow it (the caller leaves out what cannot:
    meshes that all lie in one plane); plus the local lights' patches
    (lights[7], Lights.local_ground), shadowed by those meshes, not by the
    trees. lights: the kernel's (sun_dir, sun_irradiance, sky_radiance,
    background, env_seen, env_frame, env_bg, local_ground). Shared by both
    impostor kernels."""
    tris, shadow_tris, tri_mesh, mesh_color = ground
    sun_dir, sun_rad, sky_rad = lights[0], lights[1], lights[2]
    nx, ny, nz = facing_normal(tris, tri, dx, dy, dz)
    px, py, pz = ox + t_surf * dx + 1e-4 * nx, oy + t_surf * dy + 1e-4 * ny, oz + t_surf * dz + 1e-4 * nz
    ndl = nx * sun_dir[0] + ny * sun_dir[1] + nz * sun_dir[2]
    t_sun = 0.0
    if ndl > 0.0:
        th, hit = intersect_meshes(px, py, pz, sun_dir[0], sun_dir[1], sun_dir[2], 1e-4, 1e30, shadow_tris)
        if hit < 0:
            t_sun = lookup_map(px, py, pz, -1, sun_map)
    # the dome through the trees and meshes: the surfaces' sky visibility map,
    # made once per forest from the volumes as the reference makes it
    v_r, v_g, v_b = sky_map_value(px, py, pz, tri, sky_map[0], sky_map[1], sky_map[2])
    alb = mesh_color[tri_mesh[tri]]
    e = max(ndl, 0.0) * t_sun / math.pi     # Lambert: albedo / pi times the irradiance
    # the local lights' patches (lights[7]), shadowed by the meshes, not by the trees
    l_r, l_g, l_b = 0.0, 0.0, 0.0
    if lights[7].shape[0] > 0:
        l_r, l_g, l_b = local_light(px, py, pz, nx, ny, nz, True, lights[7], shadow_tris)
    return (alb[0] * (sun_rad[0] * e + sky_rad[0] * v_r + l_r),
            alb[1] * (sun_rad[1] * e + sky_rad[1] * v_g + l_g),
            alb[2] * (sun_rad[2] * e + sky_rad[2] * v_b + l_b))


@numba.njit(**NJIT_INLINE)
def finish_pixel(ox, oy, oz, dx, dy, dz, T, cr, cg, cb, za, zw, tri, t_surf, cos_f, far, ground, sun_map, sky_map,
                 lights, rgb, alpha, depth, deep_cap, deep_s, deep_n, row, col):
    """Close a pixel after its trees (colour cr, cg, cb and transmittance T so
    far; za / zw the opacity-weighted depth): the surface at t_surf (shaded by
    shade_ground unless the trees in front hide it) or the sky behind, written
    to the film's arrays at (row, col) with its deep samples. Shared by both
    impostor kernels. The film comes as its arrays, not as the Film tuple: see
    kernels/__init__ on writes in parallel loops."""
    bg_rad = (lights[3][0], lights[3][1], lights[3][2])
    if lights[4]:          # a textured dome, seen
        bg_rad = latlong_rgb(lights[6], lights[5], dx, dy, dz)
    r0, g0, b0 = cr, cg, cb            # the trees' light alone, for the deep samples
    a_out = 1.0 - T
    if tri >= 0 and T < 1e-5:
        za += T * t_surf * cos_f        # the trees in front hide the surface: no shadow rays for it
        zw += T
        a_out = 1.0
    elif tri >= 0:
        sr, sg, sb = shade_ground(ox, oy, oz, dx, dy, dz, t_surf, tri, ground, sun_map, sky_map, lights)
        cr += T * sr
        cg += T * sg
        cb += T * sb
        za += T * t_surf * cos_f
        zw += T
        a_out = 1.0
    else:
        cr += T * bg_rad[0]
        cg += T * bg_rad[1]
        cb += T * bg_rad[2]
    if deep_cap > 0:
        deep_close(deep_s, deep_n, row, col, deep_cap, T, r0, g0, b0, cr, cg, cb, tri, t_surf * cos_f, far, bg_rad)
    rgb[row, col, 0] = cr
    rgb[row, col, 1] = cg
    rgb[row, col, 2] = cb
    alpha[row, col] = a_out
    depth[row, col] = za / zw if zw > 0.0 else np.inf


@numba.njit(**NJIT_TILE)
def _impostor_tile(tile, camera, depth_sort, billboards, bb_dscale, tree, textures, ground, sun_map, sky_map, lights,
                   film):
    """Screen tile `tile` of render_impostors (its loop body, a function of its
    own: kernels/__init__ NJIT_TILE)."""
    camera, billboards, bb_dscale, tree, textures = (borrow(camera), borrow(billboards), borrow(bb_dscale), borrow(tree),
                                                     borrow(textures))
    ground, sun_map, sky_map, lights, film = borrow(ground), borrow(sun_map), borrow(sky_map), borrow(lights), borrow(film)
    cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height = camera
    bb_centre, bb_right, bb_up, bb_normal, bb_rect, bb_tex, bb_instance = billboards
    tex, tex_off, tex_w, tex_h, tex_ch = textures
    tris, g_shadow, g_mesh, g_color = ground
    l_sun, l_rad, l_sky, l_bg = lights[0], lights[1], lights[2], lights[3]
    l_seen, l_frame, l_env = lights.env_seen, lights.env_frame, lights.env_bg
    rgb, alpha, depth, deep_cap, deep_s, deep_n = film
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    hits = hit_buffer(tree)
    layers = hits.shape[0]        # a ray meets each billboard at most once
    layer_inst = np.empty(layers, np.int64)
    stack = np.empty(STACK, np.int32)
    layer_t = np.empty(layers)
    layer_key = np.empty(layers)
    layer_rgba = np.empty((layers, 4))
    order = np.empty(layers, np.int64)
    for pix in range(TILE * TILE):
        row, col = tile_pixel(tile, pix, width)
        if row >= height or col >= width:
            continue
        ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off,
                                            (col + 0.5) / width, (row + 0.5) / height)
        cos_f = dx * fwdx + dy * fwdy + dz * fwdz
        t_near, t_far = near / cos_f, far / cos_f
        t_surf, tri = intersect_meshes(ox, oy, oz, dx, dy, dz, t_near, t_far, tris)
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
                deep_add(deep_s, deep_n, row, col, deep_cap, zl, zl, ts * layer_rgba[L, 0], ts * layer_rgba[L, 1], ts * layer_rgba[L, 2],
                         layer_rgba[L, 3])
            za += T * layer_rgba[L, 3] * layer_t[L] * cos_f
            zw += T * layer_rgba[L, 3]
            T *= 1.0 - layer_rgba[L, 3]
        finish_pixel(ox, oy, oz, dx, dy, dz, T, cr, cg, cb, za, zw, tri, t_surf, cos_f, far,
                     (tris, g_shadow, g_mesh, g_color), sun_map,
                     sky_map, (l_sun, l_rad, l_sky, l_bg, l_seen, l_frame, l_env, lights.local_ground), rgb, alpha, depth, deep_cap,
                     deep_s, deep_n, row, col)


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
