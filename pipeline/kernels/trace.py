"""The tile driver and the surface shader that every render kernel shares.

A render kernel (the volume's, the impostors', the blend's) is a per-ray
function, `trace`, over the trees: what they composite along one camera ray in
front of the first surface. Everything else about a pixel is here, once:

- trace_tile walks a TILE x TILE screen tile pixel by pixel (ss x ss rays a
  pixel, at the centres of an ss x ss grid), makes each camera ray, clips it to
  the camera's near and far depths, finds the first mesh it meets, calls the
  kernel's `trace`, closes the ray (the surface through shade_surface, hidden
  when the trees in front leave less than `hide_t` of it, or the sky behind),
  averages the pixel's rays and writes the film (colour, alpha, camera depth,
  the deep samples that close a deep pixel, the dome's share of the colour).
- shade_surface is the one Lambert surface (albedo / pi) every kernel shades:
  under the sun (shadowed by the meshes, then by what the kernel's
  `surface_light` says the trees let through), the dome (the surface's
  cosine-weighted sky visibility, from `surface_light`) and the local lights
  (their light at the point, from `surface_light`).

`trace` and `surface_light` are numba functions passed as arguments with what
they read (scene, lit): numba compiles trace_tile once for each kernel's pair,
and an inlined trace makes the kernel's code one function, as it was when each
kernel had its own loop (no call a ray). Their contracts:

    trace(scene, r, row, col, sub, ox, oy, oz, dx, dy, dz, cos_f, t_near, t_surf, tri)
      -> (T, lr, lg, lb, za, zw, dr, dg, db, tri, samples, overflow)

the transmittance T the trees leave, their light (lr, lg, lb) and its dome
share (dr, dg, db), the opacity-weighted camera depth sum za over weight zw,
the surface to close the ray with (tri, -1 for none: a kernel may drop it),
the samples taken and whether a per-ray buffer overflowed. r is the film's
row, row the image's (they differ when the film is a band of rows), sub the
ray's index within its pixel.

    surface_light(lit, sun_open, hx, hy, hz, px, py, pz, nx, ny, nz, tri, foot, T, row, col, sub)
      -> (t_sun, v_r, v_g, v_b, l_r, l_g, l_b, samples)

at the surface point h (p: h moved off the surface along its normal n, where
shadow rays start; foot: the long side of the ray's pixel there, camera.surface_foot,
which picks the level of a surface sky map): the trees' transmittance to the sun (0 unless sun_open:
the sun above the surface and no mesh in the way), the
surface's sky visibility per colour (the dome's radiance times it is the dome's
light) and the local lights' irradiance / pi per colour.

The method in the project's words: docs/method.md, section 6a.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from . import NJIT_INLINE
from .camera import TILE, camera_ray, facing_normal, intersect_meshes, pixel_foot, surface_foot, tile_pixel
from .deep import deep_add
from .dome import latlong_rgb

SURFACE_OFFSET = 1e-4      # world units a shadow ray starts off its surface, along the normal


@numba.njit(**NJIT_INLINE)
def sky_seen(background, env_seen, env_frame, env_bg, dx, dy, dz):
    """What a ray that escapes sees: the background radiance, or the textured
    dome's map in its direction when the dome is seen (dome.lights)."""
    if env_seen:
        return latlong_rgb(env_bg, env_frame, dx, dy, dz)
    return background[0], background[1], background[2]


@numba.njit(**NJIT_INLINE)
def shade_surface(ox, oy, oz, dx, dy, dz, t_surf, tri, foot, tris, shadow_tris, albedo, sun_dir, sun_irr, sky_rad,
                  surface_light, lit, T, row, col, sub):
    """Radiance (r, g, b, samples) of the surface a camera ray (o, d) meets at
    t_surf, triangle tri of tris (its pixel foot world units wide there, across
    the view; camera.surface_foot its long side on the surface):
    Lambert, albedo / pi, under the sun's irradiance sun_irr (per colour, on a
    plane facing it) where the sun is
    above the surface, no mesh of shadow_tris blocks it and the trees let t_sun
    through; the dome's radiance sky_rad times the sky visibility; and the
    local lights. The trees' part comes from the kernel's surface_light (the
    module's docstring)."""
    nx, ny, nz = facing_normal(tris, tri, dx, dy, dz)
    foot = surface_foot(foot, nx, ny, nz, dx, dy, dz)
    hx, hy, hz = ox + t_surf * dx, oy + t_surf * dy, oz + t_surf * dz
    px, py, pz = hx + SURFACE_OFFSET * nx, hy + SURFACE_OFFSET * ny, hz + SURFACE_OFFSET * nz
    ndl = nx * sun_dir[0] + ny * sun_dir[1] + nz * sun_dir[2]
    sun_open = False
    if ndl > 0.0:
        th, hit = intersect_meshes(px, py, pz, sun_dir[0], sun_dir[1], sun_dir[2], SURFACE_OFFSET, 1e30,
                                   shadow_tris)
        sun_open = hit < 0
    t_sun, v_r, v_g, v_b, l_r, l_g, l_b, samples = surface_light(lit, sun_open, hx, hy, hz, px, py, pz, nx, ny, nz,
                                                                 tri, foot, T, row, col, sub)
    e = max(ndl, 0.0) * t_sun / math.pi
    return (albedo[0] * (sun_irr[0] * e + sky_rad[0] * v_r + l_r),
            albedo[1] * (sun_irr[1] * e + sky_rad[1] * v_g + l_g),
            albedo[2] * (sun_irr[2] * e + sky_rad[2] * v_b + l_b), samples)


@numba.njit(**NJIT_INLINE)
def trace_tile(tile, camera, row0, ss, hide_t, trace, scene, surface_light, lit, ground, lights, film, dome_share):
    """Render screen tile `tile` (camera.tile_pixel) of the film (camera.Film,
    its rgb (rows, W, 3), alpha and depth (rows, W): image rows row0 ..
    row0 + rows - 1) with ss x ss rays a pixel: the module's docstring. ground:
    (tris, shadow_tris, tri_mesh, mesh_color), the meshes the rays meet, those
    that can shadow a surface and their albedo; lights: camera.Lights (the sun,
    the dome, what escaping rays see); dome_share: (rows, W, 3), the dome's share
    of each pixel's colour, or empty for none. Returns (samples, overflow) over
    the tile's rays."""
    cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height = camera
    tris, shadow_tris, tri_mesh, mesh_color = ground
    sun_dir, sun_irr, sky_rad, background = lights[0], lights[1], lights[2], lights[3]
    env_seen, env_frame, env_bg = lights[5], lights[6], lights[7]
    rgb, alpha, depth, deep_cap, deep_s, deep_n = film
    split = dome_share.shape[0] > 0
    rows = rgb.shape[0]
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    samples = 0
    overflow = False
    for pix in range(TILE * TILE):
        r, col = tile_pixel(tile, pix, width)
        if r >= rows or col >= width:
            continue
        row = row0 + r
        acc_r, acc_g, acc_b, acc_a, acc_z, acc_zw = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        acc_dr, acc_dg, acc_db = 0.0, 0.0, 0.0
        for sy in range(ss):
            for sx in range(ss):
                sub = sy * ss + sx
                ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off,
                                                    (col + (sx + 0.5) / ss) / width, (row + (sy + 0.5) / ss) / height)
                cos_f = dx * fwdx + dy * fwdy + dz * fwdz
                # clipping planes are camera depths; t is distance along the ray
                t_near, t_far = near / cos_f, far / cos_f
                t_surf, tri = intersect_meshes(ox, oy, oz, dx, dy, dz, t_near, t_far, tris)
                T, lr, lg, lb, za, zw, dr, dg, db, tri, ns, over = trace(scene, r, row, col, sub, ox, oy, oz, dx, dy,
                                                                         dz, cos_f, t_near, t_surf, tri)
                samples += ns
                if over:
                    overflow = True
                if tri >= 0 and T < hide_t:
                    # the trees in front hide the surface: no shadow rays for it
                    za += T * t_surf * cos_f
                    zw += T
                    acc_a += 1.0
                    if deep_cap > 0:
                        deep_add(deep_s, deep_n, r, col, deep_cap, t_surf * cos_f, t_surf * cos_f, 0.0, 0.0, 0.0, 1.0)
                elif tri >= 0:
                    s_r, s_g, s_b, ns = shade_surface(ox, oy, oz, dx, dy, dz, t_surf, tri,
                                                      pixel_foot(ortho, focal, h_ap, width, t_surf, cos_f), tris,
                                                      shadow_tris,
                                                      mesh_color[tri_mesh[tri]], sun_dir, sun_irr, sky_rad,
                                                      surface_light, lit, T, row, col, sub)
                    samples += ns
                    lr += T * s_r
                    lg += T * s_g
                    lb += T * s_b
                    za += T * t_surf * cos_f
                    zw += T
                    acc_a += 1.0
                    if deep_cap > 0:
                        deep_add(deep_s, deep_n, r, col, deep_cap, t_surf * cos_f, t_surf * cos_f, s_r, s_g, s_b, 1.0)
                else:
                    b_r, b_g, b_b = sky_seen(background, env_seen, env_frame, env_bg, dx, dy, dz)
                    lr += T * b_r
                    lg += T * b_g
                    lb += T * b_b
                    acc_a += 1.0 - T
                    if deep_cap > 0 and (b_r != 0.0 or b_g != 0.0 or b_b != 0.0):
                        # the sky: light with no opacity, behind everything
                        deep_add(deep_s, deep_n, r, col, deep_cap, far, far, b_r, b_g, b_b, 0.0)
                acc_r += lr
                acc_g += lg
                acc_b += lb
                acc_dr += dr
                acc_dg += dg
                acc_db += db
                if zw > 0.0:
                    acc_z += za
                    acc_zw += zw
        inv_n = 1.0 / (ss * ss)
        rgb[r, col, 0] = acc_r * inv_n
        rgb[r, col, 1] = acc_g * inv_n
        rgb[r, col, 2] = acc_b * inv_n
        alpha[r, col] = acc_a * inv_n
        depth[r, col] = acc_z / acc_zw if acc_zw > 0.0 else np.inf
        if split:
            dome_share[r, col, 0] = acc_dr * inv_n
            dome_share[r, col, 1] = acc_dg * inv_n
            dome_share[r, col, 2] = acc_db * inv_n
    return samples, overflow
