"""View-direction texture synthesis kernels (paper 3.2).

A fixed-direction tile is a 3D point set: texel (row, col) of a tile W world
units wide, with depth Z (signed distance from the plane through the tree's
centre, positive away from the viewer), sits at view coordinates

    X = -Z (towards the viewer), Y = (col + 0.5) / res * W - W / 2 (right),
    Z_up = W / 2 - (row + 0.5) / res * W (up)

(the paper's frame: x the view direction, y right, z up). A 3x3 matrix t (the
paper's t00..t11) takes it into the target view's coordinates, where it is
splatted over the target texels its footprint covers; texels that several
points reach average them. Every texel is splatted, empty ones too, so a
target texel that no point reached is *missing* (count 0), which an empty
texel is not: hole filling touches only the missing ones.
Channels: 0-2 premultiplied colour, 3 opacity, 4 depth.

The method in the project's words: docs/method.md, section 3 (the paper mode's view textures).
"""
from __future__ import annotations

import math

import numba

from . import NJIT, NJIT_INLINE


@numba.njit(**NJIT)
def splat(src, t, width, acc, count):
    """Accumulate tile src (res, res, 5) warped by t (3x3) into acc (n, n, 5)
    (colour, opacity, opacity * depth, summed) and count (n, n)."""
    res = src.shape[0]
    n = acc.shape[0]
    h = max(0.5, 0.5 * n / res)
    inv_w = 1.0 / width
    for r in range(res):
        yu = width * (0.5 - (r + 0.5) / res)
        for c in range(res):
            xr = width * ((c + 0.5) / res - 0.5)
            xb = -src[r, c, 4]
            X = t[0, 0] * xb + t[0, 1] * xr + t[0, 2] * yu
            Y = t[1, 0] * xb + t[1, 1] * xr + t[1, 2] * yu
            Z = t[2, 0] * xb + t[2, 1] * xr + t[2, 2] * yu
            u = (Y * inv_w + 0.5) * n - 0.5
            v = (0.5 - Z * inv_w) * n - 0.5
            c0 = max(0, int(math.ceil(u - h)))
            c1 = min(n - 1, int(math.ceil(u + h)) - 1)
            r0 = max(0, int(math.ceil(v - h)))
            r1 = min(n - 1, int(math.ceil(v + h)) - 1)
            a = src[r, c, 3]
            for rr in range(r0, r1 + 1):
                for cc in range(c0, c1 + 1):
                    acc[rr, cc, 0] += src[r, c, 0]
                    acc[rr, cc, 1] += src[r, c, 1]
                    acc[rr, cc, 2] += src[r, c, 2]
                    acc[rr, cc, 3] += a
                    acc[rr, cc, 4] += a * (-X)
                    count[rr, cc] += 1


@numba.njit(**NJIT)
def resolve(acc, count, out):
    """Averages of the splats, then missing texels (count 0) from their 8
    neighbours that were reached; a texel with no reached neighbour stays empty.
    out: (n, n, 5) colour, opacity, depth. Returns the number of texels filled."""
    n = acc.shape[0]
    for r in range(n):
        for c in range(n):
            k = count[r, c]
            if k > 0:
                for ch in range(4):
                    out[r, c, ch] = acc[r, c, ch] / k
                out[r, c, 4] = acc[r, c, 4] / acc[r, c, 3] if acc[r, c, 3] > 0 else 0.0
    filled = 0
    for r in range(n):
        for c in range(n):
            if count[r, c] > 0:
                continue
            m = 0
            s0 = s1 = s2 = s3 = sz = wz = 0.0     # scalars: no allocation per texel
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr, cc = r + dr, c + dc
                    if (dr or dc) and 0 <= rr < n and 0 <= cc < n and count[rr, cc] > 0:
                        m += 1
                        s0 += out[rr, cc, 0]
                        s1 += out[rr, cc, 1]
                        s2 += out[rr, cc, 2]
                        s3 += out[rr, cc, 3]
                        sz += out[rr, cc, 3] * out[rr, cc, 4]
                        wz += out[rr, cc, 3]
            if m > 0:
                out[r, c, 0] = s0 / m
                out[r, c, 1] = s1 / m
                out[r, c, 2] = s2 / m
                out[r, c, 3] = s3 / m
                out[r, c, 4] = sz / wz if wz > 0 else 0.0
                filled += 1
    return filled


@numba.njit(**NJIT)
def reduce_blend(warped, weights, ss, out):
    """Blend the warped views (k, n*ss, n*ss, 5) by weights and box-reduce by ss
    into out (n, n, 5); depth is opacity-weighted."""
    n = out.shape[0]
    inv = 1.0 / (ss * ss)
    for r in range(n):
        for c in range(n):
            a0 = a1 = a2 = a3 = za = 0.0          # scalars: no allocation per texel
            for k in range(warped.shape[0]):
                w = weights[k]
                if w == 0.0:
                    continue
                for i in range(ss):
                    for j in range(ss):
                        y, x = r * ss + i, c * ss + j
                        a0 += w * warped[k, y, x, 0]
                        a1 += w * warped[k, y, x, 1]
                        a2 += w * warped[k, y, x, 2]
                        a3 += w * warped[k, y, x, 3]
                        za += w * warped[k, y, x, 3] * warped[k, y, x, 4]
            out[r, c, 0] = a0 * inv
            out[r, c, 1] = a1 * inv
            out[r, c, 2] = a2 * inv
            out[r, c, 3] = a3 * inv
            out[r, c, 4] = za / a3 if a3 > 0 else 0.0


@numba.njit(**NJIT)
def halve(src, out):
    """One mip level: out (r, r, 5) from src (2r, 2r, 5), 2x2 boxes; colour and
    opacity averaged, depth opacity-weighted (0 where the box is empty)."""
    r = out.shape[0]
    for i in range(r):
        for j in range(r):
            c0 = c1 = c2 = a = za = 0.0
            for di in range(2):
                for dj in range(2):
                    y, x = 2 * i + di, 2 * j + dj
                    c0 += src[y, x, 0]
                    c1 += src[y, x, 1]
                    c2 += src[y, x, 2]
                    a += src[y, x, 3]
                    za += src[y, x, 4] * src[y, x, 3]
            out[i, j, 0] = 0.25 * c0
            out[i, j, 1] = 0.25 * c1
            out[i, j, 2] = 0.25 * c2
            out[i, j, 3] = 0.25 * a
            out[i, j, 4] = za / a if a > 0 else 0.0


# The gather (inverse) warp: per texel of the target view, an orthographic ray
# into the tree, met with each fixed view's tile by its depth (the blend mode's
# parallax correction, kernels/blend.view_sample, on float tiles). m is the
# 3x3 change of frame S^T F: rows the fixed view's back, right, up axes, columns
# the target's; a target point at depth lam behind its plane, right xr, up yu,
# has fixed-view coordinates m @ (-lam, xr, yu), depth -(m @ ...)[0].


@numba.njit(**NJIT_INLINE)
def _src_xy(m, xr, yu, lam, r, width):
    sr = -lam * m[1, 0] + xr * m[1, 1] + yu * m[1, 2]
    su = -lam * m[2, 0] + xr * m[2, 1] + yu * m[2, 2]
    return (sr / width + 0.5) * r - 0.5, (0.5 - su / width) * r - 0.5


@numba.njit(**NJIT_INLINE)
def _corners(src, x, y):
    r = src.shape[0]
    xf, yf = math.floor(x), math.floor(y)
    fx, fy = x - xf, y - yf
    c0, r0 = min(max(int(xf), 0), r - 1), min(max(int(yf), 0), r - 1)
    c1, r1 = min(max(int(xf) + 1, 0), r - 1), min(max(int(yf) + 1, 0), r - 1)
    return r0, r1, c0, c1, (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy


@numba.njit(**NJIT_INLINE)
def _fetch_az(src, x, y):
    """Bilinear opacity and opacity-weighted depth of tile src at texel (x col, y row)."""
    r0, r1, c0, c1, w00, w10, w01, w11 = _corners(src, x, y)
    a = w00 * src[r0, c0, 3] + w10 * src[r0, c1, 3] + w01 * src[r1, c0, 3] + w11 * src[r1, c1, 3]
    az = (w00 * src[r0, c0, 3] * src[r0, c0, 4] + w10 * src[r0, c1, 3] * src[r0, c1, 4]
          + w01 * src[r1, c0, 3] * src[r1, c0, 4] + w11 * src[r1, c1, 3] * src[r1, c1, 4])
    return a, az / a if a > 1e-12 else 0.0


@numba.njit(**NJIT_INLINE)
def _target(m, width, n, row, col):
    """Target texel (row, col) of n across: (right, up, m00 * depth of the view's centre plane there)."""
    yu = width * (0.5 - (row + 0.5) / n)
    xr = width * ((col + 0.5) / n - 0.5)
    return xr, yu, xr * m[0, 1] + yu * m[0, 2]


@numba.njit(**NJIT_INLINE)
def _outside(x, y, r):
    return x < -0.5 or y < -0.5 or x > r - 0.5 or y > r - 0.5


@numba.njit(**NJIT)
def gather_start(src, m, width, w, start):
    """Add to start (n, n, 2) this view's (w a lam, w a) where each target ray
    crosses the view's centre plane, lam the depth its tile holds there."""
    n, r = start.shape[0], src.shape[0]
    if m[0, 0] <= 1e-6:
        return
    for row in range(n):
        for col in range(n):
            xr, yu, off = _target(m, width, n, row, col)
            x, y = _src_xy(m, xr, yu, off / m[0, 0], r, width)
            if _outside(x, y, r):
                continue
            a, z = _fetch_az(src, x, y)
            if a > 1e-6:
                start[row, col, 0] += w * a * (z + off) / m[0, 0]
                start[row, col, 1] += w * a


@numba.njit(**NJIT)
def gather(src, m, width, iterations, w, start, acc):
    """Add this view's sample of every target ray, weighted by w, to acc
    (n, n, 5): w colour, w opacity, w opacity * depth. Each ray starts at the
    depth of start (gather_start's estimate; its own view's plane where none)
    and moves `iterations` times to the depth the tile holds where it points."""
    n, r = acc.shape[0], src.shape[0]
    if m[0, 0] <= 1e-6:
        return
    for row in range(n):
        for col in range(n):
            xr, yu, off = _target(m, width, n, row, col)
            lam = start[row, col, 0] / start[row, col, 1] if start[row, col, 1] > 0 else off / m[0, 0]
            x, y = _src_xy(m, xr, yu, lam, r, width)
            out = False
            for _ in range(iterations):
                if _outside(x, y, r):
                    out = True
                    break
                a, z = _fetch_az(src, x, y)
                if a <= 1e-6:
                    break
                lam = (z + off) / m[0, 0]
                x, y = _src_xy(m, xr, yu, lam, r, width)
            if out or _outside(x, y, r):
                continue
            r0, r1, c0, c1, w00, w10, w01, w11 = _corners(src, x, y)
            for ch in range(4):
                acc[row, col, ch] += w * (w00 * src[r0, c0, ch] + w10 * src[r0, c1, ch] + w01 * src[r1, c0, ch]
                                          + w11 * src[r1, c1, ch])
            a = w00 * src[r0, c0, 3] + w10 * src[r0, c1, 3] + w01 * src[r1, c0, 3] + w11 * src[r1, c1, 3]
            acc[row, col, 4] += w * a * lam
