"""Sampling a prototype's voxel grid (numba, no pxr).

Points are flat float32 arrays in C order of (nx, ny, nz); grid coordinates
g = (p_local - origin) * inv_spacing, so the grid's box is [0, n - 1]. Values
sit on the points and are interpolated trilinearly. Occupancy blocks of BLOCK
cells hold the largest value a trilinear sample inside the block can see.
Instance matrices are world-to-local affine 3x4; the ray parameter t is the
same in world and local space.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba

from . import NJIT, NJIT_INLINE

BLOCK_SHIFT = 2
BLOCK = 1 << BLOCK_SHIFT     # occupancy block edge, in cells

# the trees' density placed in the world, as kernels take it: every prototype's
# points from proto_off[p] (dims, box in grid coordinates, origin, 1 / spacing,
# gamma), its occupancy blocks from occ_off[p] (occ_dims), and per instance its
# prototype and world-to-local matrix
Grids = namedtuple("Grids", "density proto_off proto_dims proto_box origin inv_spacing gamma occ occ_off "
                            "occ_dims inst_proto w2l")


@numba.njit(**NJIT_INLINE)
def cell_inside(nx, ny, nz, x, y, z):
    """Cell (i, j, k) and fractions of a point known to lie in the grid's box
    (a midpoint of a ray segment clipped to it): no bounds test, clamped."""
    i = min(int(x), nx - 2)
    j = min(int(y), ny - 2)
    k = min(int(z), nz - 2)
    return i, j, k, x - i, y - j, z - k


@numba.njit(**NJIT_INLINE)
def gather(flat, base, channels, c, sy, sx, fx, fy, fz):
    """Trilinear value of channel c of an interleaved array (base: corner's first value)."""
    b = base + c
    sy *= channels
    sx *= channels
    c00 = flat[b] * (1 - fz) + flat[b + channels] * fz
    c01 = flat[b + sy] * (1 - fz) + flat[b + sy + channels] * fz
    c10 = flat[b + sx] * (1 - fz) + flat[b + sx + channels] * fz
    c11 = flat[b + sx + sy] * (1 - fz) + flat[b + sx + sy + channels] * fz
    return (c00 * (1 - fy) + c01 * fy) * (1 - fx) + (c10 * (1 - fy) + c11 * fy) * fx


@numba.njit(**NJIT_INLINE)
def gather4(flat, base, sy, sx, fx, fy, fz):
    """Trilinear values of all four channels of a 4-interleaved array at once
    (base: the corner's first value; sy, sx: point strides): one weight
    computation, the four channels of a point read together."""
    sy *= 4
    sx *= 4
    wz0, wz1 = 1 - fz, fz
    r0 = r1 = r2 = r3 = 0.0
    for c, w in ((0, (1 - fx) * (1 - fy)), (sy, (1 - fx) * fy), (sx, fx * (1 - fy)), (sx + sy, fx * fy)):
        b = base + c
        wa = w * wz0
        wb = w * wz1
        r0 += wa * flat[b] + wb * flat[b + 4]
        r1 += wa * flat[b + 1] + wb * flat[b + 5]
        r2 += wa * flat[b + 2] + wb * flat[b + 6]
        r3 += wa * flat[b + 3] + wb * flat[b + 7]
    return r0, r1, r2, r3


@numba.njit(**NJIT_INLINE)
def gather2(flat, base, sy, sx, fx, fy, fz):
    """gather4() for a 2-interleaved array."""
    sy *= 2
    sx *= 2
    wz0, wz1 = 1 - fz, fz
    r0 = r1 = 0.0
    for c, w in ((0, (1 - fx) * (1 - fy)), (sy, (1 - fx) * fy), (sx, fx * (1 - fy)), (sx + sy, fx * fy)):
        b = base + c
        wa = w * wz0
        wb = w * wz1
        r0 += wa * flat[b] + wb * flat[b + 2]
        r1 += wa * flat[b + 1] + wb * flat[b + 3]
    return r0, r1


@numba.njit(**NJIT_INLINE)
def cell_empty(occ, occ_off, by, bz, i, j, k):
    """True when the occupancy block of cell (i, j, k) has no density (every
    trilinear sample in the cell is then exactly 0)."""
    return occ[occ_off + ((i >> BLOCK_SHIFT) * by + (j >> BLOCK_SHIFT)) * bz + (k >> BLOCK_SHIFT)] <= 0.0


@numba.njit(**NJIT_INLINE)
def block_exit(x, y, z, gx, gy, gz, igx, igy, igz):
    """Ray parameter (in units of the step of g) at which the point (x, y, z) of
    the grid (x, y, z >= 0) leaves its occupancy block along g; igx, igy, igz
    are the reciprocals of g's components."""
    s = 1e30
    p = (x, y, z)
    g = (gx, gy, gz)
    ig = (igx, igy, igz)
    for a in range(3):
        lo = float((int(p[a]) >> BLOCK_SHIFT) << BLOCK_SHIFT)
        if g[a] > 1e-12:
            s = min(s, (lo + BLOCK - p[a]) * ig[a])
        elif g[a] < -1e-12:
            s = min(s, (lo - p[a]) * ig[a])
    return max(s, 0.0)


@numba.njit(**NJIT)
def local_ray(w2l, inst, ox, oy, oz, dx, dy, dz):
    """The world ray o + t d in an instance's local space (same t)."""
    m = w2l[inst]
    lox = m[0, 0] * ox + m[0, 1] * oy + m[0, 2] * oz + m[0, 3]
    loy = m[1, 0] * ox + m[1, 1] * oy + m[1, 2] * oz + m[1, 3]
    loz = m[2, 0] * ox + m[2, 1] * oy + m[2, 2] * oz + m[2, 3]
    ldx = m[0, 0] * dx + m[0, 1] * dy + m[0, 2] * dz
    ldy = m[1, 0] * dx + m[1, 1] * dy + m[1, 2] * dz
    ldz = m[2, 0] * dx + m[2, 1] * dy + m[2, 2] * dz
    return lox, loy, loz, ldx, ldy, ldz


@numba.njit(**NJIT_INLINE)
def grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz, dx, dy, dz):
    """The world ray in instance inst's grid coordinates (prototype p), same t:
    (g0x, g0y, g0z, gdx, gdy, gdz, |d_local|)."""
    lox, loy, loz, ldx, ldy, ldz = local_ray(w2l, inst, ox, oy, oz, dx, dy, dz)
    isx, isy, isz = inv_spacing[p, 0], inv_spacing[p, 1], inv_spacing[p, 2]
    return ((lox - origin[p, 0]) * isx, (loy - origin[p, 1]) * isy, (loz - origin[p, 2]) * isz,
            ldx * isx, ldy * isy, ldz * isz, math.sqrt(ldx * ldx + ldy * ldy + ldz * ldz))
