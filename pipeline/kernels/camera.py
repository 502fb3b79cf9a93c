"""Camera rays and triangle meshes (numba, no pxr). Distances in world units.

The method in the project's words: docs/method.md, section 6a.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba

from . import NJIT_INLINE

TILE = 16              # camera rays are traced in TILE x TILE pixel tiles

# What every render kernel takes, grouped (numba passes a named tuple as one value):
# the camera (camera_ray's parameters, clipping depths, image size in pixels),
Camera = namedtuple("Camera", "to_world ortho focal h_ap v_ap h_off v_off near far width height")
# the lights (the sun's direction and irradiance on a plane facing it, the dome's
# radiance, what rays that escape see; a textured dome: env_on, whether escaping
# rays see its map (env_seen), its frame and its map as seen and filtered for the
# camera samples' and the surfaces' sums, dome.lights), and the film the kernel
# writes (colour, alpha, camera depth; deep samples when deep_cap > 0, see deep.py).
# The local lights as the impostor kernels take them (scene/local_lights.for_impostors):
# local_ground their patches for the surfaces, local_trees one lump per light (or per
# emitting side) for the texels, local_scale and local_base how a texel's light is
# made from its baked parts (0: not at all). The volume kernel takes its own patches.
Lights = namedtuple("Lights", "sun_dir sun_irradiance sky_radiance background env_on env_seen env_frame env_bg "
                              "env_sky env_surf local_ground local_trees local_scale local_base")
Film = namedtuple("Film", "rgb alpha depth deep_cap deep_s deep_n")


def camera_of(cam, width: int, height: int) -> Camera:
    """The kernels' Camera from a scene record's camera (records.Camera)."""
    import numpy as np

    return Camera(np.ascontiguousarray(cam.to_world, np.float64), bool(cam.orthographic), float(cam.focal_length),
                  float(cam.h_aperture), float(cam.v_aperture), float(cam.h_offset), float(cam.v_offset),
                  float(cam.near), float(cam.far), int(width), int(height))


@numba.njit(**NJIT_INLINE)
def tile_count(rows, width):
    """Number of TILE x TILE tiles covering rows x width pixels."""
    return ((rows + TILE - 1) // TILE) * ((width + TILE - 1) // TILE)


@numba.njit(**NJIT_INLINE)
def tile_pixel(tile, pix, width):
    """(row, column) of pixel pix (0 .. TILE^2 - 1, row by row) of a tile; square
    tiles keep neighbouring rays on the same data while it is in cache. The
    caller skips pixels past the image's last row or column."""
    ntx = (width + TILE - 1) // TILE
    return (tile // ntx) * TILE + pix // TILE, (tile % ntx) * TILE + pix % TILE


@numba.njit(**NJIT_INLINE)
def camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, u, v):
    """Ray (origin, unit direction) through image position (u, v) in [0, 1]^2,
    v down: a pinhole at the camera, or parallel rays from an orthographic window."""
    fx = (2.0 * u - 1.0) * 0.5 * h_ap + h_off
    fy = (1.0 - 2.0 * v) * 0.5 * v_ap + v_off
    ox, oy, oz = cam_to_world[0, 3], cam_to_world[1, 3], cam_to_world[2, 3]
    if ortho:
        ox += cam_to_world[0, 0] * fx + cam_to_world[0, 1] * fy
        oy += cam_to_world[1, 0] * fx + cam_to_world[1, 1] * fy
        oz += cam_to_world[2, 0] * fx + cam_to_world[2, 1] * fy
        cx, cy, cz = 0.0, 0.0, -1.0
    else:
        cx, cy, cz = fx, fy, -focal
    dx = cam_to_world[0, 0] * cx + cam_to_world[0, 1] * cy + cam_to_world[0, 2] * cz
    dy = cam_to_world[1, 0] * cx + cam_to_world[1, 1] * cy + cam_to_world[1, 2] * cz
    dz = cam_to_world[2, 0] * cx + cam_to_world[2, 1] * cy + cam_to_world[2, 2] * cz
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return ox, oy, oz, dx * inv, dy * inv, dz * inv


SLANT_COS = 1.0 / 16.0     # a pixel's footprint on a surface is taken at most 16 times its width
# A surface map's level is chosen by the footprint's long side over this, or by its
# width if larger: a mip level by the smaller derivative with the anisotropy capped.
# By the long side alone a texel at incidence 1/4 spans 4 pixel widths across the
# view and the ground's contact shadows blur (two trees at 96x96, blend impostor
# against the volume: FLIP 0.0333 read from the finest map, 0.0394 by the long side,
# 0.0340 capped at 4); by the width alone the far ground of the large forest makes
# 14 times as many tiles on its frame 80, 550 against 38 (shadowmap.sky_level).
MAX_ANISOTROPY = 4.0


@numba.njit(**NJIT_INLINE)
def pixel_foot(ortho, focal, h_ap, width, t, cos_f):
    """The width in world units of a pixel at distance t along a camera ray
    (cos_f: the ray's cosine with the view axis), across the view."""
    if ortho:
        return h_ap / width
    return t * cos_f * h_ap / (focal * width)


@numba.njit(**NJIT_INLINE)
def surface_foot(foot, nx, ny, nz, dx, dy, dz):
    """What a surface map's level is chosen by (shadowmap.sky_level) where a
    pixel's footprint falls on a surface of normal n seen along d, foot its
    width across the view (pixel_foot): the footprint's long side over
    MAX_ANISOTROPY, or its width if larger."""
    return foot * max(1.0, 1.0 / (max(abs(nx * dx + ny * dy + nz * dz), SLANT_COS) * MAX_ANISOTROPY))


@numba.njit(**NJIT_INLINE)
def facing_normal(tris, tri, dx, dy, dz):
    """Unit normal of a triangle, turned to face against the ray direction d."""
    ax, ay, az = tris[tri, 0, 0], tris[tri, 0, 1], tris[tri, 0, 2]
    e1x, e1y, e1z = tris[tri, 1, 0] - ax, tris[tri, 1, 1] - ay, tris[tri, 1, 2] - az
    e2x, e2y, e2z = tris[tri, 2, 0] - ax, tris[tri, 2, 1] - ay, tris[tri, 2, 2] - az
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    nl = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / nl, ny / nl, nz / nl
    if nx * dx + ny * dy + nz * dz > 0.0:
        return -nx, -ny, -nz
    return nx, ny, nz


@numba.njit(**NJIT_INLINE)
def intersect_meshes(ox, oy, oz, dx, dy, dz, tmin, tmax, tris):
    """Nearest triangle hit in (tmin, tmax): (t, triangle index) or (tmax, -1)."""
    best, hit = tmax, -1
    for n in range(tris.shape[0]):
        ax, ay, az = tris[n, 0, 0], tris[n, 0, 1], tris[n, 0, 2]
        e1x, e1y, e1z = tris[n, 1, 0] - ax, tris[n, 1, 1] - ay, tris[n, 1, 2] - az
        e2x, e2y, e2z = tris[n, 2, 0] - ax, tris[n, 2, 1] - ay, tris[n, 2, 2] - az
        px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
        det = e1x * px + e1y * py + e1z * pz
        if abs(det) < 1e-14:
            continue
        inv = 1.0 / det
        sx, sy, sz = ox - ax, oy - ay, oz - az
        u = (sx * px + sy * py + sz * pz) * inv
        if u < 0.0 or u > 1.0:
            continue
        qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
        v = (dx * qx + dy * qy + dz * qz) * inv
        if v < 0.0 or u + v > 1.0:
            continue
        t = (e2x * qx + e2y * qy + e2z * qz) * inv
        if tmin < t < best:
            best, hit = t, n
    return best, hit


@numba.njit(**NJIT_INLINE)
def toward_patch(spots, i, px, py, pz):
    """From world point p to local-light patch i of spots (scene/local_lights:
    position, axis, kind, rgb intensity, ...): (w the unit direction to it, d2
    the squared distance, its root, f the patch's intensity factor towards -w:
    1 for kind 0, a sphere's centre; max(a . -w, 0) for kind 1, a one-sided
    patch of normal a; sin(a, w) for kind 2, a piece of a cylinder of axis a).
    d2 is 0 (and nothing else set) when p lies on the patch. Shared by the
    volume's and the impostors' local lights."""
    wx, wy, wz = spots[i, 0] - px, spots[i, 1] - py, spots[i, 2] - pz
    d2 = wx * wx + wy * wy + wz * wz
    if d2 <= 1e-20:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    dist = math.sqrt(d2)
    wx, wy, wz = wx / dist, wy / dist, wz / dist
    kind = spots[i, 6]
    c = -(spots[i, 3] * wx + spots[i, 4] * wy + spots[i, 5] * wz)
    f = 1.0
    if kind == 1.0:
        f = max(c, 0.0)
    elif kind == 2.0:
        f = math.sqrt(max(1.0 - c * c, 0.0))
    return wx, wy, wz, d2, dist, f
