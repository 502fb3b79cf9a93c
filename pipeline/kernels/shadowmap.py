"""Deep shadow maps of shadow cards (numba, no pxr).

The shadow cards face a fixed light (the sun, or the zenith for sky cards), so
the transmittance towards that light is a function of the point alone. A deep
shadow map stores it in light space: a grid over the cards' footprint seen
from the light, each texel listing the cards that cover its centre as
(height along the light direction, transmittance 1 - opacity, instance). A
point's transmittance is the product over the entries above it (nearer the
light), bilinear between the four texels around it; an instance can be left
out (a billboard texel is not shadowed by its own tree's card: that shadow is
baked). One lookup replaces a BVH walk over the cards with a texture fetch per
card met; the cards and their light are the same in every frame, so the
delegate builds the map once and reuses it.

Layout: texel (i, j) of an (na, nb) grid owns entries off[i * nb + j] ..
off[i * nb + j + 1] of ent_h, ent_t, ent_inst. Light space: a = p . e1,
b = p . e2, h = p . d (d towards the light).

The method in the project's words: docs/method.md, section 5 (shadow cards).
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from . import NJIT, NJIT_INLINE, NJIT_PARALLEL
from .texture import sample

BANDS = 16     # rows of the map are rasterised in bands, one thread a band


@numba.njit(**NJIT_PARALLEL)
def _rasterise(fill, frame, a0, b0, texel, na, nb, centre, right, up, normal, rect, tex_id, instance,
               tex, tex_off, tex_w, tex_h, tex_ch, counts, off, ent_h, ent_t, ent_inst):
    """Pass 1 (fill False): count the entries per texel. Pass 2: write them.
    A band of rows visits every card in order, so a texel's entries come in
    card order whatever the threads do."""
    for band in prange(BANDS):
        _rasterise_rows(fill, band * na // BANDS, (band + 1) * na // BANDS - 1, frame, a0, b0, texel, na, nb,
                        centre, right, up, normal, rect, tex_id, instance, tex, tex_off, tex_w, tex_h, tex_ch,
                        counts, off, ent_h, ent_t, ent_inst)


@numba.njit(**NJIT)
def _rasterise_rows(fill, row_lo, row_hi, frame, a0, b0, texel, na, nb, centre, right, up, normal, rect, tex_id,
                    instance, tex, tex_off, tex_w, tex_h, tex_ch, counts, off, ent_h, ent_t, ent_inst):
    e1 = frame[0]
    e2 = frame[1]
    d = frame[2]
    for q in range(centre.shape[0]):
        dn = d[0] * normal[q, 0] + d[1] * normal[q, 1] + d[2] * normal[q, 2]
        rr = right[q, 0] ** 2 + right[q, 1] ** 2 + right[q, 2] ** 2
        uu = up[q, 0] ** 2 + up[q, 1] ** 2 + up[q, 2] ** 2
        if abs(dn) < 1e-9 or rr <= 0.0 or uu <= 0.0:
            continue        # a card edge-on to the light shadows nothing
        # the card's footprint in light space
        lo_a, hi_a, lo_b, hi_b = 1e300, -1e300, 1e300, -1e300
        for sa in (-1.0, 1.0):
            for sb in (-1.0, 1.0):
                px = centre[q, 0] + sa * right[q, 0] + sb * up[q, 0]
                py = centre[q, 1] + sa * right[q, 1] + sb * up[q, 1]
                pz = centre[q, 2] + sa * right[q, 2] + sb * up[q, 2]
                a = px * e1[0] + py * e1[1] + pz * e1[2]
                b = px * e2[0] + py * e2[1] + pz * e2[2]
                lo_a, hi_a = min(lo_a, a), max(hi_a, a)
                lo_b, hi_b = min(lo_b, b), max(hi_b, b)
        i0 = max(row_lo, int(math.floor((lo_a - a0) / texel - 0.5)))
        i1 = min(row_hi, int(math.ceil((hi_a - a0) / texel - 0.5)))
        j0 = max(0, int(math.floor((lo_b - b0) / texel - 0.5)))
        j1 = min(nb - 1, int(math.ceil((hi_b - b0) / texel - 0.5)))
        k = tex_id[q]
        chan = 3 if tex_ch[k] == 5 else 0
        cn = centre[q, 0] * normal[q, 0] + centre[q, 1] * normal[q, 1] + centre[q, 2] * normal[q, 2]
        for i in range(i0, i1 + 1):
            a = a0 + (i + 0.5) * texel
            for j in range(j0, j1 + 1):
                b = b0 + (j + 0.5) * texel
                # the light-space line through the texel centre meets the card plane at height h
                bx, by, bz = a * e1[0] + b * e2[0], a * e1[1] + b * e2[1], a * e1[2] + b * e2[2]
                hgt = (cn - (bx * normal[q, 0] + by * normal[q, 1] + bz * normal[q, 2])) / dn
                px, py, pz = bx + hgt * d[0] - centre[q, 0], by + hgt * d[1] - centre[q, 1], bz + hgt * d[2] - centre[q, 2]
                s = (px * right[q, 0] + py * right[q, 1] + pz * right[q, 2]) / rr
                u = (px * up[q, 0] + py * up[q, 1] + pz * up[q, 2]) / uu
                if s < -1.0 or s > 1.0 or u < -1.0 or u > 1.0:
                    continue
                op = sample(tex, tex_off[k], tex_w[k], tex_h[k], tex_ch[k], rect[q], s, u, chan)
                op = min(max(op, 0.0), 1.0)
                if op <= 0.0:
                    continue
                t = i * nb + j
                if fill:
                    e = off[t] + counts[t]
                    ent_h[e] = hgt
                    ent_t[e] = 1.0 - op
                    ent_inst[e] = instance[q]
                counts[t] += 1


def build(direction, centre, right, up, normal, rect, tex_id, instance, tex, tex_off, tex_w, tex_h, tex_ch,
          texel: float):
    """The deep shadow map of the cards towards `direction` at `texel` world units.

    Returns a tuple for lookup(): (frame 3x3 rows e1 e2 d, a0, b0, texel, na, nb,
    off, ent_h, ent_t, ent_inst). With no cards, a 1x1 map with no entries."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(helper, d)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    frame = np.ascontiguousarray(np.stack([e1, e2, d]))
    n = len(centre)
    if n:
        corners = np.concatenate([centre + sa * right + sb * up for sa in (-1, 1) for sb in (-1, 1)])
        a, b = corners @ e1, corners @ e2
        a0, b0 = float(a.min()) - texel, float(b.min()) - texel
        na = int(math.ceil((a.max() - a0) / texel)) + 2
        nb = int(math.ceil((b.max() - b0) / texel)) + 2
    else:
        a0 = b0 = 0.0
        na = nb = 1
    counts = np.zeros(na * nb, np.int32)
    empty_f, empty_i = np.zeros(1), np.zeros(1, np.int64)
    args = (frame, a0, b0, float(texel), na, nb, centre, right, up, normal, rect, tex_id, instance,
            tex, tex_off, tex_w, tex_h, tex_ch)
    _rasterise(False, *args, counts, empty_i, empty_f, empty_f, empty_i)
    off = np.zeros(na * nb + 1, np.int64)
    np.cumsum(counts, out=off[1:])
    total = int(off[-1])
    ent_h = np.zeros(max(total, 1))
    ent_t = np.ones(max(total, 1), np.float32)
    ent_inst = np.full(max(total, 1), -1, np.int64)
    counts[:] = 0
    _rasterise(True, *args, counts, off, ent_h, ent_t, ent_inst)
    return frame, a0, b0, float(texel), na, nb, off, ent_h, ent_t, ent_inst


@numba.njit(**NJIT_INLINE)
def _texel_transmittance(t, h, skip, off, ent_h, ent_t, ent_inst):
    T = 1.0
    for e in range(off[t], off[t + 1]):
        if ent_h[e] > h and ent_inst[e] != skip:
            T *= ent_t[e]
    return T


@numba.njit(**NJIT_INLINE)
def lookup(px, py, pz, skip, frame, a0, b0, texel, na, nb, off, ent_h, ent_t, ent_inst):
    """Transmittance towards the map's light from point p, leaving out the
    cards of instance `skip` (-1: none): bilinear between the four texels
    around p, each the product of its entries above p."""
    a = px * frame[0, 0] + py * frame[0, 1] + pz * frame[0, 2]
    b = px * frame[1, 0] + py * frame[1, 1] + pz * frame[1, 2]
    h = px * frame[2, 0] + py * frame[2, 1] + pz * frame[2, 2]
    x = (a - a0) / texel - 0.5
    y = (b - b0) / texel - 0.5
    i = int(math.floor(x))
    j = int(math.floor(y))
    fx, fy = x - i, y - j
    T = 0.0
    for di in range(2):
        ii = i + di
        wi = fx if di else 1.0 - fx
        for dj in range(2):
            jj = j + dj
            w = wi * (fy if dj else 1.0 - fy)
            if w <= 0.0:
                continue
            if ii < 0 or jj < 0 or ii >= na or jj >= nb:
                T += w          # outside every card's footprint: unshadowed
            else:
                T += w * _texel_transmittance(ii * nb + jj, h, skip, off, ent_h, ent_t, ent_inst)
    return T


@numba.njit(**NJIT_INLINE)
def lookup_map(px, py, pz, skip, m):
    """lookup() with the map as the tuple build() returns."""
    return lookup(px, py, pz, skip, m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9])


# A surface sky map's layout row (packing.SkyTiles.groups), per plane group and level:
# origin (0-2), axes u (3-5) and v (6-8), the grid's corner along them (9, 10), its texel
# (11), texels along u and v (12, 13), its first texel in the values (14); on a group's
# level-0 row (the row its triangles name) the levels it has (15) and the pixels a texel
# may span (16), its level l on the row after it by l, the texel 2^l times the first's.
GROUP_COLUMNS = 17
LEVEL_WEIGHT = 1e-4         # a level weighted less than this in a read is not read
LEVEL_MARGIN = 1e-3         # the tiles made for a read: its levels and those this far off


@numba.njit(**NJIT_INLINE)
def sky_level(g, foot):
    """The fractional level (0 .. levels - 1) a read of a surface sky map takes
    at a point whose pixel spans foot world units (0: the finest level), g the
    group's level-0 row: the level whose texel spans g[16] pixels there."""
    levels, pixels = g[15], g[16]
    if levels <= 1.0 or pixels <= 0.0 or foot <= 0.0:
        return 0.0
    return min(max(math.log2(foot * pixels / g[11]), 0.0), levels - 1.0)


@numba.njit(**NJIT_INLINE)
def _bilinear_sky(px, py, pz, g, sky_map):
    """Bilinear read at p of one level's grid (layout row g) of sky_map."""
    rx, ry, rz = px - g[0], py - g[1], pz - g[2]
    u = (rx * g[3] + ry * g[4] + rz * g[5] - g[9]) / g[11]
    v = (rx * g[6] + ry * g[7] + rz * g[8] - g[10]) / g[11]
    nu, nv, off = int(g[12]), int(g[13]), int(g[14])
    u = min(max(u, 0.0), nu - 1.0)
    v = min(max(v, 0.0), nv - 1.0)
    i = min(int(u), max(nu - 2, 0))
    j = min(int(v), max(nv - 2, 0))
    fu, fv = u - i, v - j
    i1, j1 = min(i + 1, nu - 1), min(j + 1, nv - 1)
    t00, t01, t10, t11 = off + i * nv + j, off + i * nv + j1, off + i1 * nv + j, off + i1 * nv + j1
    a = sky_map[t00, 0] * (1 - fv) + sky_map[t01, 0] * fv
    b = sky_map[t10, 0] * (1 - fv) + sky_map[t11, 0] * fv
    r = a * (1 - fu) + b * fu
    if sky_map.shape[1] == 1:
        return r, r, r
    a = sky_map[t00, 1] * (1 - fv) + sky_map[t01, 1] * fv
    b = sky_map[t10, 1] * (1 - fv) + sky_map[t11, 1] * fv
    g_ = a * (1 - fu) + b * fu
    a = sky_map[t00, 2] * (1 - fv) + sky_map[t01, 2] * fv
    b = sky_map[t10, 2] * (1 - fv) + sky_map[t11, 2] * fv
    return r, g_, a * (1 - fu) + b * fu


@numba.njit(**NJIT_INLINE)
def sky_map_value(px, py, pz, tri, foot, tri_group, groups, sky_map):
    """The surface sky visibility of triangle tri's plane group at p (1 where
    the triangle has no map: nothing but the dome above): (r, g, b), from
    sky_map (texels, C): C = 1 one value for all three, C = 3 a textured
    dome's light per colour. A surface beyond every map sees the whole dome: 1
    (C = 1) or the map's last row, the unshadowed light (C = 3). Bilinear in
    the map's level for a pixel of foot world units there (sky_level), linear
    between the two levels around it: a far surface reads a coarse level, whose
    texels each hold the mean over their area (packing.SkyTiles)."""
    gi = tri_group[tri]
    if gi < 0:
        if sky_map.shape[1] == 3:
            n = sky_map.shape[0] - 1
            return sky_map[n, 0], sky_map[n, 1], sky_map[n, 2]
        return 1.0, 1.0, 1.0
    lev = sky_level(groups[gi], foot)
    l0 = int(lev)
    f = lev - l0
    if f < LEVEL_WEIGHT:
        return _bilinear_sky(px, py, pz, groups[gi + l0], sky_map)
    if f > 1.0 - LEVEL_WEIGHT:
        return _bilinear_sky(px, py, pz, groups[gi + l0 + 1], sky_map)
    r0, g0, b0 = _bilinear_sky(px, py, pz, groups[gi + l0], sky_map)
    r1, g1, b1 = _bilinear_sky(px, py, pz, groups[gi + l0 + 1], sky_map)
    return r0 + f * (r1 - r0), g0 + f * (g1 - g0), b0 + f * (b1 - b0)
