"""Ray-marching kernels of the reference renderer (paper section 2).

Model: emission-absorption with single scattering of a distant sun and a
constant dome (UsdLux units: the sun's irradiance E on a plane facing it, the
dome's radiance L), integrated per segment exactly for piecewise-constant
extinction:

    L_pix = sum_k T_k (1 - exp(-tau_k)) * S_k / tau_k  +  T_end * L_background
    tau_k = sum_j sigma_j len_j,   S_k = sum_j sigma_j len_j c_j (p_j E Ts_j + L Vs_j)

(k: segments of length dt along the ray; j: trees overlapping segment k, each
sampled at the midpoint of its own overlap len_j, so box edges are exact)

sigma_j = gamma_j * rho_j * |d_local| (extinction per world unit along the ray),
c_j the colour as single-scattering albedo, p_j the phase function normalised
over the sphere (isotropic 1/(4 pi) or Henyey-Greenstein), Ts_j = exp(-tau_sun)
the transmittance to the sun (its optical depth precomputed per voxel point
and interpolated as optical depth) and Vs_j the dome seen from the point
through the forest and meshes (the mean transmittance over K directions, plus
its first moment for anisotropic phases). Surfaces are Lambertian (albedo/pi):
E cos T_sun / pi with the shadow ray integrated through the trees, plus L times
their cosine-weighted sky visibility. A sample's own segment is counted once,
so the sum converges to the continuous model as dt -> 0 (see docs/method.md).

Layout (see grid.py): every prototype's points start at point proto_off[p]:
`density` alone (shadow rays) and `rgba` interleaving density and colour, 4
values a point (camera rays, one corner computation for all four). Distances
are world units, angles radians.
"""
from __future__ import annotations

import math

from collections import namedtuple

import numba
import numpy as np
from numba import prange

from . import NJIT, NJIT_INLINE, NJIT_PARALLEL, NJIT_TILE, borrow, keep
from .bvh import STACK, candidates, hit_buffer, ray_box, ray_box_rcp, reciprocal
from .camera import (
    intersect_meshes,
    tile_count,
    toward_patch,
)
from .deep import deep_add
from .dome import latlong_rgb
from .grid import (
    block_exit,
    cell_empty,
    cell_inside,
    gather,
    gather2,
    gather4,
    grid_ray,
)
from .shadowmap import sky_map_value
from .trace import trace_tile

TAU_OPAQUE = 14.0      # shadow rays stop past this optical depth (transmittance < 1e-6)
HIT_VALUES = 14        # per tree a camera ray meets: grid origin, direction, gamma |d|, phase, 1 / direction, g d

# render_volume's arguments, grouped by what they are (numba passes a named tuple as one value)
March = namedtuple("March", "row0 subsamples dt light_dt skip exact_t min_transmittance depth_mode "
                            "depth_origin segments sky_dirs sky_tris exact_sky_t sky_rotate sky_surface_k drawn spots "
                            "dome_share")
Looks = namedtuple("Looks", "rgba light light_off nch shading aniso")
Surfaces = namedtuple("Surfaces", "tris tri_mesh mesh_color tri_group groups sky_map")


@numba.njit(**NJIT_INLINE)
def _dda_axis(cell, g0, gd):
    """One axis of a grid walk from cell index `cell` along g0 + t gd: (step
    sign, t between face crossings, t of the next crossing); a still axis never crosses."""
    if gd > 0.0:
        return 1, 1.0 / gd, (cell + 1 - g0) / gd
    if gd < 0.0:
        return -1, -1.0 / gd, (cell - g0) / gd
    return 0, 0.0, 1e300


@numba.njit(**NJIT_INLINE)
def march_density(density, base, nx, ny, nz, gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, skip, occ, occ_off,
                  by, bz, g_len, tau_before):
    """Optical depth of one grid along g0 + t gd over [t0, t1] (t0 < t1, the
    segment inside the grid's box); g_len converts a density to extinction per
    unit t (gamma |d_local|). Returns (tau, cells or samples taken).

    dt <= 0 (the default, light_step 0): exact. The ray is walked cell by cell
    (3D DDA); inside a cell the trilinear density along the ray is a cubic in
    t, which Simpson's rule integrates exactly from its values at the cell's
    entry, middle and exit (the exit value is the next cell's entry: the field
    is continuous across faces). dt > 0: equal segments of at most dt sampled
    at their midpoints (error O(dt^2); kept to show convergence to the exact
    integral).

    With skip, a cell in an empty occupancy block adds exactly 0 (the block's
    occupancy bounds every corner of its cells, so the field is 0 on its
    faces too), and the walk stops once tau_before plus the optical depth
    passes TAU_OPAQUE."""
    if dt > 0.0:
        return _march_steps(density, base, nx, ny, nz, gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, skip, occ,
                            occ_off, by, bz, g_len, tau_before)
    stop = (TAU_OPAQUE - tau_before) / g_len if skip else 1e300
    im, jm, km = nx - 2, ny - 2, nz - 2
    syz = ny * nz
    # the cell of the segment's first point, nudged inside so a start on a face picks the cell ahead
    tn = t0 + 1e-7 * (t1 - t0)
    i = max(0, min(int(gx0 + tn * gdx), im))
    j = max(0, min(int(gy0 + tn * gdy), jm))
    k = max(0, min(int(gz0 + tn * gdz), km))
    # per axis: the step's sign, the ray parameter between crossings, the next crossing
    sx, ix_t, tx = _dda_axis(i, gx0, gdx)
    sy, iy_t, ty = _dda_axis(j, gy0, gdy)
    sz, iz_t, tz = _dda_axis(k, gz0, gdz)
    acc = 0.0
    cells = 0
    ta = t0
    fa = -1.0          # the field at ta, not yet known
    while ta < t1:
        tb = min(tx, ty, tz, t1)
        if tb > ta:
            if skip and cell_empty(occ, occ_off, by, bz, i, j, k):
                fa = 0.0
            else:
                b = base + (i * ny + j) * nz + k
                d000, d001 = density[b], density[b + 1]
                d010, d011 = density[b + nz], density[b + nz + 1]
                d100, d101 = density[b + syz], density[b + syz + 1]
                d110, d111 = density[b + syz + nz], density[b + syz + nz + 1]
                if fa < 0.0:
                    fa = _trilinear(d000, d001, d010, d011, d100, d101, d110, d111,
                                    gx0 + ta * gdx - i, gy0 + ta * gdy - j, gz0 + ta * gdz - k)
                tm = 0.5 * (ta + tb)
                fm = _trilinear(d000, d001, d010, d011, d100, d101, d110, d111,
                                gx0 + tm * gdx - i, gy0 + tm * gdy - j, gz0 + tm * gdz - k)
                fb = _trilinear(d000, d001, d010, d011, d100, d101, d110, d111,
                                gx0 + tb * gdx - i, gy0 + tb * gdy - j, gz0 + tb * gdz - k)
                acc += (tb - ta) * (fa + 4.0 * fm + fb) * (1.0 / 6.0)
                fa = fb
                cells += 1
                if acc > stop:
                    break   # exp(-tau) < 1e-6: no light gets through
            ta = tb
        # step into the next cell across the nearest face
        if tx <= ty and tx <= tz:
            i += sx
            tx += ix_t
            if i < 0 or i > im:
                break
        elif ty <= tz:
            j += sy
            ty += iy_t
            if j < 0 or j > jm:
                break
        else:
            k += sz
            tz += iz_t
            if k < 0 or k > km:
                break
    return g_len * acc, cells


@numba.njit(**NJIT_INLINE)
def _trilinear(d000, d001, d010, d011, d100, d101, d110, d111, fx, fy, fz):
    """The trilinear value inside a cell of corners d_ijk at fractions (fx, fy, fz)."""
    c00 = d000 + (d001 - d000) * fz
    c01 = d010 + (d011 - d010) * fz
    c10 = d100 + (d101 - d100) * fz
    c11 = d110 + (d111 - d110) * fz
    c0 = c00 + (c01 - c00) * fy
    c1 = c10 + (c11 - c10) * fy
    return c0 + (c1 - c0) * fx


@numba.njit(**NJIT_INLINE)
def _march_steps(density, base, nx, ny, nz, gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, skip, occ, occ_off,
                 by, bz, g_len, tau_before):
    """march_density() in equal steps of at most dt, sampled at their midpoints."""
    nseg = max(1, int(math.ceil((t1 - t0) / dt)))
    h_dt = (t1 - t0) / nseg
    g = g_len * h_dt
    acc_stop = (TAU_OPAQUE - tau_before) / g if skip else 1e300
    t = t0 + 0.5 * h_dt
    x, y, z = gx0 + t * gdx, gy0 + t * gdy, gz0 + t * gdz
    sx, sy, sz = h_dt * gdx, h_dt * gdy, h_dt * gdz
    im, jm, km = nx - 2, ny - 2, nz - 2
    syz = ny * nz
    acc = 0.0
    samples = 0
    for _ in range(nseg):
        i = min(int(x), im)
        j = min(int(y), jm)
        k = min(int(z), km)
        if skip and cell_empty(occ, occ_off, by, bz, i, j, k):
            x += sx
            y += sy
            z += sz
            continue
        fx, fy, fz = x - i, y - j, z - k
        b = base + (i * ny + j) * nz + k
        c00 = density[b] * (1 - fz) + density[b + 1] * fz
        c01 = density[b + nz] * (1 - fz) + density[b + nz + 1] * fz
        c10 = density[b + syz] * (1 - fz) + density[b + syz + 1] * fz
        c11 = density[b + syz + nz] * (1 - fz) + density[b + syz + nz + 1] * fz
        acc += (c00 * (1 - fy) + c01 * fy) * (1 - fx) + (c10 * (1 - fy) + c11 * fy) * fx
        samples += 1
        if acc > acc_stop:
            break   # exp(-tau) < 1e-6: no light gets through
        x += sx
        y += sy
        z += sz
    return g * acc, samples


# world_tau and dome_seen are compiled apart, not inlined: inlined at their
# call sites in render_volume they made its compile several times longer.
@numba.njit(**NJIT)
def world_tau(ox, oy, oz, dx, dy, dz, t_max, dt, skip, grids, bvh, hits, stack):
    """Optical depth along the world ray o + t d, 0 < t < t_max, through every
    tree the BVH says it meets: each tree's overlap marched like a shadow ray
    of the light pass (steps of at most dt, exact at its box's faces), so a
    surface's shadow integrates the same field as a voxel's. Stops past
    TAU_OPAQUE when skip. grids: the trees' density (grid.Grids); bvh: their
    boxes. Returns (tau, samples)."""
    density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off, occ_dims, \
        inst_proto, w2l = grids
    n = candidates(ox, oy, oz, dx, dy, dz, 0.0, t_max, bvh, hits, stack)
    tau = 0.0
    samples = 0
    for h in range(n):
        inst = hits[h]
        p = inst_proto[inst]
        gx0, gy0, gz0, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz, dx, dy, dz)
        bx = proto_box[p]
        t0, t1 = ray_box(gx0, gy0, gz0, gdx, gdy, gdz, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5], 0.0, t_max)
        if t0 >= t1:
            continue
        d_tau, ns = march_density(density, proto_off[p], proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2],
                                  gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, skip, occ, occ_off[p],
                                  occ_dims[p, 1], occ_dims[p, 2], gamma[p] * dlen, tau)
        tau += d_tau
        samples += ns
        if skip and tau > TAU_OPAQUE:
            break
    return tau, samples


@numba.njit(**NJIT_TILE)
def _light_instance(k, insts, points, pts_off, pts_count, dirs, dir_rad, sky, nch, light_dt, skip, grids, cast_items,
                    cast_off, cast_count, cast_m, cast_d, g2w, tris, light_off, out, total):
    """Instance insts[k] of light_grids (which see): its loop body, a function of
    its own (kernels/__init__ NJIT_TILE)."""
    insts, points, pts_off, pts_count, dirs, dir_rad = (borrow(insts), borrow(points), borrow(pts_off),
                                                        borrow(pts_count), borrow(dirs), borrow(dir_rad))
    grids, cast_items, cast_off, cast_count, cast_m = (borrow(grids), borrow(cast_items), borrow(cast_off),
                                                       borrow(cast_count), borrow(cast_m))
    cast_d, g2w, tris, light_off, out, total = (borrow(cast_d), borrow(g2w), borrow(tris), borrow(light_off),
                                                borrow(out), borrow(total))
    density, proto_off, proto_dims, proto_box, _, _, gamma, occ, occ_off, occ_dims, inst_proto, _ = grids
    ndir = dirs.shape[0]
    i = insts[k]
    p = inst_proto[i]
    ny, nz = proto_dims[p, 1], proto_dims[p, 2]
    g = g2w[k]
    for q in range(pts_count[p]):
        flat = points[pts_off[p] + q]
        ii = float(flat // (ny * nz))
        jj = float((flat // nz) % ny)
        kk = float(flat % nz)
        s0, s1x, s1y, s1z = 0.0, 0.0, 0.0, 0.0
        t_r, t_g, t_b = 0.0, 0.0, 0.0
        m_rx, m_ry, m_rz, m_gx, m_gy, m_gz, m_bx, m_by, m_bz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for c in range(ndir):
            if sky and tris.shape[0] > 0:
                wx = g[0, 0] * ii + g[0, 1] * jj + g[0, 2] * kk + g[0, 3]
                wy = g[1, 0] * ii + g[1, 1] * jj + g[1, 2] * kk + g[1, 3]
                wz = g[2, 0] * ii + g[2, 1] * jj + g[2, 2] * kk + g[2, 3]
                _, hit = intersect_meshes(wx, wy, wz, dirs[c, 0], dirs[c, 1], dirs[c, 2], 0.0, 1e30, tris)
                if hit >= 0:
                    continue
            tau = 0.0
            e0 = cast_off[k, c]
            for e in range(e0, e0 + cast_count[k, c]):
                j = cast_items[e]
                pj = inst_proto[j]
                m = cast_m[e]
                gx0 = m[0, 0] * ii + m[0, 1] * jj + m[0, 2] * kk + m[0, 3]
                gy0 = m[1, 0] * ii + m[1, 1] * jj + m[1, 2] * kk + m[1, 3]
                gz0 = m[2, 0] * ii + m[2, 1] * jj + m[2, 2] * kk + m[2, 3]
                gdx, gdy, gdz, dlen = cast_d[e, 0], cast_d[e, 1], cast_d[e, 2], cast_d[e, 3]
                nx, nyj, nzj = proto_dims[pj, 0], proto_dims[pj, 1], proto_dims[pj, 2]
                bx = proto_box[pj]
                t0, t1 = ray_box_rcp(gx0, gy0, gz0, cast_d[e, 4], cast_d[e, 5], cast_d[e, 6], bx[0], bx[1],
                                     bx[2], bx[3], bx[4], bx[5], 0.0, 1e30)
                if t0 >= t1:
                    continue
                d_tau, ns = march_density(density, proto_off[pj], nx, nyj, nzj, gx0, gy0, gz0, gdx, gdy,
                                          gdz, t0, t1, light_dt, skip, occ, occ_off[pj], occ_dims[pj, 1],
                                          occ_dims[pj, 2], gamma[pj] * dlen, tau)
                tau += d_tau
                total[k] += ns
                if skip and tau > TAU_OPAQUE:
                    break
            if not sky:
                out[light_off[k] + nch * flat] = tau
                continue
            tr = math.exp(-tau)
            if nch == 4 or nch == 13:
                lr, lg, lb = tr * dir_rad[c, 0], tr * dir_rad[c, 1], tr * dir_rad[c, 2]
                t_r += lr
                t_g += lg
                t_b += lb
                if nch == 13:
                    m_rx += lr * dirs[c, 0]
                    m_ry += lr * dirs[c, 1]
                    m_rz += lr * dirs[c, 2]
                    m_gx += lg * dirs[c, 0]
                    m_gy += lg * dirs[c, 1]
                    m_gz += lg * dirs[c, 2]
                    m_bx += lb * dirs[c, 0]
                    m_by += lb * dirs[c, 1]
                    m_bz += lb * dirs[c, 2]
                continue
            s0 += tr
            s1x += tr * dirs[c, 0]
            s1y += tr * dirs[c, 1]
            s1z += tr * dirs[c, 2]
        if sky:
            b = light_off[k] + nch * flat
            if nch == 4 or nch == 13:
                out[b + 1] = t_r / ndir
                out[b + 2] = t_g / ndir
                out[b + 3] = t_b / ndir
                if nch == 13:
                    out[b + 4] = 3.0 * m_rx / ndir
                    out[b + 5] = 3.0 * m_ry / ndir
                    out[b + 6] = 3.0 * m_rz / ndir
                    out[b + 7] = 3.0 * m_gx / ndir
                    out[b + 8] = 3.0 * m_gy / ndir
                    out[b + 9] = 3.0 * m_gz / ndir
                    out[b + 10] = 3.0 * m_bx / ndir
                    out[b + 11] = 3.0 * m_by / ndir
                    out[b + 12] = 3.0 * m_bz / ndir
                continue
            out[b + 1] = s0 / ndir
            if nch == 5:
                out[b + 2] = 3.0 * s1x / ndir
                out[b + 3] = 3.0 * s1y / ndir
                out[b + 4] = 3.0 * s1z / ndir


@numba.njit(**NJIT_PARALLEL)
def light_grids(insts, points, pts_off, pts_count, dirs, dir_rad, sky, nch, light_dt, skip, grids,
                cast_items, cast_off, cast_count, cast_m, cast_d, g2w, tris, light_off, out):
    """Per instance of insts (row k of cast_off, cast_count, g2w and light_off
    belongs to instance insts[k]: the light is made for the instances a frame
    can see, not the whole forest), per listed voxel point (points[pts_off[p]:][:pts_count[p]],
    flat indices of prototype p's grid): shadow rays along every direction of
    dirs through the whole forest. out is flat float32, nch values a point: a
    point of instance insts[k] starts at light_off[k] + nch * point.

    sky=False: dirs is the sun alone; its optical depth tau goes to channel 0
    (interpolated as optical depth, which is smooth along the light, not as
    exp(-tau), which is not).
    sky=True: dirs are K directions of equal solid angle 4 pi / K over the
    sphere; channel 1 gets the mean transmittance s0 = (1/4pi) int T dw
    (interpolated linearly: at a dense surface s0 falls faster than linearly
    within the first voxel, so this overestimates it there; interpolating
    -log s0 instead underestimates it by more, measured against Mitsuba 3) and,
    with nch = 5, channels 2..4 the first-order moment s1 = (3/4pi) int T w dw
    (the dome's light seen through a phase of asymmetry g is L (s0 + g s1 . d)
    to first order in spherical harmonics; exactly L s0 when isotropic). A
    direction that meets a mesh (g2w: instance grid -> world, 3x4) is dark.
    A textured dome (nch 4, or 13 with HG): each direction's transmittance is
    weighted by its radiance dir_rad[c] (rgb, the map filtered to the
    directions' spacing), so channels 1..3 hold the dome's light s0 per colour
    and 4..12 its first moments (colour-major: 4 + 3 colour + axis).

    cast_items[cast_off[k, c]:][:cast_count[k, c]] lists the instances that can
    shadow instance i along direction c (itself included). Entry e carries
    cast_m[e] (3x4), i's grid coordinates to the caster's, and cast_d[e] = (the
    direction in the caster's grid coordinates, |direction in its local space|,
    the direction's reciprocals). grids: the trees' density (grid.Grids). Returns
    the number of trilinear samples."""
    n_inst = insts.shape[0]
    total = np.zeros(n_inst, np.int64)
    for k in prange(n_inst):
        _light_instance(np.int64(k), insts, points, pts_off, pts_count, dirs, dir_rad, sky, nch, light_dt, skip, grids,
                        cast_items, cast_off, cast_count, cast_m, cast_d, g2w, tris, light_off, out, total)
    return total.sum()



@numba.njit(**NJIT_INLINE)
def _sky_add(acc, acc_g, acc_b, tr, env_on, env_frame, env_map, wx, wy, wz):
    """A dome sum's accumulators after one more direction w seen with
    transmittance tr: tr itself (one value for all colours), or with a textured
    dome (env_on) tr times the map's radiance along w, per colour."""
    if env_on:
        lr, lg, lb = latlong_rgb(env_map, env_frame, wx, wy, wz)
        return acc + tr * lr, acc_g + tr * lg, acc_b + tr * lb
    return acc + tr, acc_g, acc_b


SKY_CHUNK = 64      # surface points a task of surface_sky's parallel loop


@numba.njit(**NJIT_TILE)
def _surface_sky_chunk(chunk, centres, normals, spread, ids, dirs, env_on, env_frame, env_map, light_dt, skip, grids,
                       bvh, tris, out, total):
    """Points chunk * SKY_CHUNK ... of surface_sky (which see): its loop body, a
    function of its own (kernels/__init__ NJIT_TILE)."""
    centres, normals, spread, ids, dirs = borrow(centres), borrow(normals), borrow(spread), borrow(ids), borrow(dirs)
    env_frame, env_map = borrow(env_frame), borrow(env_map)
    grids, bvh, tris, out, total = borrow(grids), borrow(bvh), borrow(tris), borrow(out), borrow(total)
    hits = hit_buffer(bvh)
    stack = np.empty(STACK, np.int32)
    for q in range(chunk * SKY_CHUNK, min((chunk + 1) * SKY_CHUNK, centres.shape[0])):
        nx_, ny_, nz_ = normals[q, 0], normals[q, 1], normals[q, 2]
        # an orthonormal frame about the normal (Duff et al. 2017)
        sg = 1.0 if nz_ >= 0.0 else -1.0
        a = -1.0 / (sg + nz_)
        b = nx_ * ny_ * a
        tx, ty, tz = 1.0 + sg * nx_ * nx_ * a, sg * b, -sg * nx_
        bx_, by_, bz_ = b, sg + ny_ * ny_ * a, -ny_
        eps = 1e-4
        cx, cy, cz = centres[q, 0] + eps * nx_, centres[q, 1] + eps * ny_, centres[q, 2] + eps * nz_
        spread_on = False
        for e in range(6):
            if spread[q, e] != 0.0:
                spread_on = True
        acc, acc_g, acc_b = 0.0, 0.0, 0.0
        for c in range(dirs.shape[0]):
            ox, oy, oz = cx, cy, cz
            if spread_on:
                # the texel's area: each direction from its own point, uniform over the
                # texel (from the texel's index, so the value is its own whatever the batch)
                s0, s1, _ = _unit3(ids[q] * 4099 + c)
                s0, s1 = s0 - 0.5, s1 - 0.5
                ox += s0 * spread[q, 0] + s1 * spread[q, 3]
                oy += s0 * spread[q, 1] + s1 * spread[q, 4]
                oz += s0 * spread[q, 2] + s1 * spread[q, 5]
            dx = dirs[c, 0] * tx + dirs[c, 1] * bx_ + dirs[c, 2] * nx_
            dy = dirs[c, 0] * ty + dirs[c, 1] * by_ + dirs[c, 2] * ny_
            dz = dirs[c, 0] * tz + dirs[c, 1] * bz_ + dirs[c, 2] * nz_
            _, hit = intersect_meshes(ox, oy, oz, dx, dy, dz, eps, 1e30, tris)
            if hit >= 0:
                continue
            tau, ns = world_tau(ox, oy, oz, dx, dy, dz, 1e30, light_dt, skip, grids, bvh, hits, stack)
            total[chunk] += ns
            acc, acc_g, acc_b = _sky_add(acc, acc_g, acc_b, math.exp(-tau), env_on, env_frame, env_map, dx, dy, dz)
        out[q, 0] = acc / dirs.shape[0]
        if env_on:
            out[q, 1] = acc_g / dirs.shape[0]
            out[q, 2] = acc_b / dirs.shape[0]


@numba.njit(**NJIT_PARALLEL)
def surface_sky(centres, normals, spread, ids, dirs, env_on, env_frame, env_map, light_dt, skip, grids, bvh, tris,
                out):
    """Cosine-weighted visibility of the dome from surface points: out[n, 0] =
    (1/pi) int_hemisphere T(w) cos dw, estimated by the mean transmittance over
    dirs (K directions cosine-distributed about +Z, rotated to each point's
    normal) through the trees and meshes. With a textured dome (env_on) out[n]
    is rgb, each direction weighted by the map's radiance there (env_map, the
    map filtered to K directions; env_frame: world -> map). spread (n, 6): two
    vectors in the surface, per point; where either is nonzero the estimate is
    the mean over the parallelogram they span about the point (a texel's
    area), each direction from its own uniform point in it, drawn from the
    point's id (ids, n). Returns samples taken."""
    m = centres.shape[0]
    n = (m + SKY_CHUNK - 1) // SKY_CHUNK
    total = np.zeros(n, np.int64)
    for c in prange(n):
        _surface_sky_chunk(np.int64(c), centres, normals, spread, ids, dirs, env_on, env_frame, env_map, light_dt,
                           skip, grids, bvh, tris, out, total)
    return total.sum()


@numba.njit(**NJIT_INLINE)
def phase(shading, g, cos_theta):
    """Phase function, normalised over the sphere (1/sr): isotropic 1/(4 pi),
    or Henyey-Greenstein of asymmetry g; cos_theta between the light's travel
    and the scattered direction (here: camera ray . direction to the sun)."""
    if shading == 1:
        d = 1.0 + g * g - 2.0 * g * cos_theta
        return (1.0 - g * g) / (4.0 * math.pi * d * math.sqrt(d))
    return 1.0 / (4.0 * math.pi)


@numba.njit(**NJIT_INLINE)
def _unit3(seed):
    """Three numbers in [0, 1) from an integer seed (splitmix64, three rounds)."""
    z = np.uint64(seed)
    out0, out1, out2 = 0.0, 0.0, 0.0
    for j in range(3):
        z = z + np.uint64(0x9E3779B97F4A7C15)
        m = z
        m = (m ^ (m >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        m = (m ^ (m >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        m = m ^ (m >> np.uint64(31))
        u = float(m >> np.uint64(11)) * (1.0 / 9007199254740992.0)
        if j == 0:
            out0 = u
        elif j == 1:
            out1 = u
        else:
            out2 = u
    return out0, out1, out2


@numba.njit(**NJIT_INLINE)
def sky_seed(rotate, row, col, ray, step):
    """dome_seen's seed for a camera sample (pixel, sub-pixel ray, step along
    it), the same on every run of the same rotate; -1 when the directions are
    not to be turned (rotate < 0). rotate: the render's seed (0, 1, ...: other
    seeds give other, equally converged, turnings; the reference's noise floor)."""
    if rotate < 0:
        return -1
    h = ((row * 1000003 + col) * 1009 + ray) * 1048573 + step + rotate * 0x2545F4914F6CDD1D
    return h & 0x3FFFFFFFFFFFFFFF


@numba.njit(**NJIT)
def dome_seen(px, py, pz, dx, dy, dz, shading, g, dirs, seed, env_on, env_frame, env_map, tris, light_dt, skip, grids,
              bvh, hits, stack):
    """The dome's light scattered towards the camera at world point p, per unit
    dome radiance: (4 pi / K) sum_c phase(d . w_c) T(p, w_c) over the K
    directions w_c of equal solid angle (dirs) turned by a random rotation drawn
    from seed (seed < 0: not turned), T the transmittance along w_c through
    every tree (world_tau) and 0 where a mesh blocks it; d the camera ray's
    direction. Isotropic: the mean transmittance. A rotated equal-area set
    averages to the integral over rotations, so each sample's quadrature error
    is noise that the samples along a ray and a pixel's rays average out,
    instead of the same bias at every sample. A textured dome (env_on): each
    direction weighted by the map's radiance (env_map filtered to K
    directions), so the value is light, per colour. Returns (r, g, b, samples)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    if seed >= 0:
        # a uniformly random unit quaternion (Shoemake) and its rotation matrix
        u1, u2, u3 = _unit3(seed)
        a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
        qx, qy = a * math.sin(2.0 * math.pi * u2), a * math.cos(2.0 * math.pi * u2)
        qz, qw = b * math.sin(2.0 * math.pi * u3), b * math.cos(2.0 * math.pi * u3)
        r00, r01, r02 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qz * qw), 2.0 * (qx * qz + qy * qw)
        r10, r11, r12 = 2.0 * (qx * qy + qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qx * qw)
        r20, r21, r22 = 2.0 * (qx * qz - qy * qw), 2.0 * (qy * qz + qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)
    acc, acc_g, acc_b = 0.0, 0.0, 0.0
    samples = 0
    for c in range(dirs.shape[0]):
        vx, vy, vz = dirs[c, 0], dirs[c, 1], dirs[c, 2]
        wx = r00 * vx + r01 * vy + r02 * vz
        wy = r10 * vx + r11 * vy + r12 * vz
        wz = r20 * vx + r21 * vy + r22 * vz
        if tris.shape[0] > 0:
            _, hit = intersect_meshes(px, py, pz, wx, wy, wz, 0.0, 1e30, tris)
            if hit >= 0:
                continue
        tau, ns = world_tau(px, py, pz, wx, wy, wz, 1e30, light_dt, skip, grids, bvh, hits, stack)
        samples += ns
        tr = math.exp(-tau)
        if shading == 1:
            tr *= 4.0 * math.pi * phase(shading, g, dx * wx + dy * wy + dz * wz)
        acc, acc_g, acc_b = _sky_add(acc, acc_g, acc_b, tr, env_on, env_frame, env_map, wx, wy, wz)
    k = dirs.shape[0]
    if env_on:
        return acc / k, acc_g / k, acc_b / k, samples
    return acc / k, acc / k, acc / k, samples


@numba.njit(**NJIT)
def surface_sky_seen(ox, oy, oz, nx_, ny_, nz_, k, seed, env_on, env_frame, env_map, tris, light_dt, skip, grids, bvh,
                     hits, stack):
    """One surface point's cosine-weighted dome visibility, (1/pi) int T cos dw,
    as the mean transmittance over k directions about the normal: a Fibonacci
    disc lifted to the hemisphere (Malley), turned about the normal by a random
    angle and its radii jittered within their rings by one random fraction
    (from seed; seed < 0: neither), so each direction is uniform over its ring's
    share of the cosine-weighted hemisphere and the mean averages to the
    integral. Through the trees (world_tau) and the meshes (tris). A textured
    dome (env_on) weights each direction by the map's radiance (env_map).
    Returns (r, g, b, samples)."""
    sg = 1.0 if nz_ >= 0.0 else -1.0
    a = -1.0 / (sg + nz_)
    b = nx_ * ny_ * a
    tx, ty, tz = 1.0 + sg * nx_ * nx_ * a, sg * b, -sg * nx_
    bx_, by_, bz_ = b, sg + ny_ * ny_ * a, -ny_
    u0, phi0 = 0.5, 0.0
    if seed >= 0:
        u0, u1, _ = _unit3(seed)
        phi0 = 2.0 * math.pi * u1
    golden = math.pi * (3.0 - math.sqrt(5.0))
    acc, acc_g, acc_b = 0.0, 0.0, 0.0
    samples = 0
    for c in range(k):
        r = math.sqrt((c + u0) / k)
        phi = (c + 0.5) * golden + phi0
        lx, ly, lz = r * math.cos(phi), r * math.sin(phi), math.sqrt(max(0.0, 1.0 - r * r))
        dx = lx * tx + ly * bx_ + lz * nx_
        dy = lx * ty + ly * by_ + lz * ny_
        dz = lx * tz + ly * bz_ + lz * nz_
        if tris.shape[0] > 0:
            _, hit = intersect_meshes(ox, oy, oz, dx, dy, dz, 1e-4, 1e30, tris)
            if hit >= 0:
                continue
        tau, ns = world_tau(ox, oy, oz, dx, dy, dz, 1e30, light_dt, skip, grids, bvh, hits, stack)
        samples += ns
        acc, acc_g, acc_b = _sky_add(acc, acc_g, acc_b, math.exp(-tau), env_on, env_frame, env_map, dx, dy, dz)
    if env_on:
        return acc / k, acc_g / k, acc_b / k, samples
    return acc / k, acc / k, acc / k, samples


@numba.njit(**NJIT)
def spot_light(px, py, pz, dx, dy, dz, shading, g, nx_, ny_, nz_, surface, spots, tris, light_dt, skip, grids, bvh,
               hits, stack):
    """Light of the local lights (sphere, rect, disk, cylinder: patches, spots) at
    world point p: per colour the sum over patches of I(w_out) / r^2 * T * f, with
    T the transmittance from p to the patch through every tree (world_tau) and 0
    where a mesh blocks it; f = phase(d . w) for a tree sample (d the camera
    ray's direction, w towards the patch) or max(n . w, 0) / pi for a surface
    (surface True, normal n). A patch's intensity towards w_out = -w: I (kind 0,
    a sphere's centre), I max(a . w_out, 0) (kind 1, a one-sided area patch of
    normal a), I sin(a, w_out) (kind 2, a piece of a cylinder of axis a).
    spots: (n, 10) position, axis, kind, rgb I (scene/local_lights.py).
    Returns (r, g, b, samples)."""
    r_, g_, b_ = 0.0, 0.0, 0.0
    samples = 0
    for i in range(spots.shape[0]):
        wx, wy, wz, d2, dist, f = toward_patch(spots, i, px, py, pz)
        if d2 <= 1e-20:
            continue
        if surface:
            f *= max(nx_ * wx + ny_ * wy + nz_ * wz, 0.0) / math.pi
        else:
            f *= phase(shading, g, dx * wx + dy * wy + dz * wz)
        if f <= 0.0:
            continue
        th, hit = intersect_meshes(px, py, pz, wx, wy, wz, 1e-4, dist, tris)
        if hit >= 0:
            continue
        tau, ns = world_tau(px, py, pz, wx, wy, wz, dist, light_dt, skip, grids, bvh, hits, stack)
        samples += ns
        t = f * math.exp(-tau) / d2
        r_ += spots[i, 7] * t
        g_ += spots[i, 8] * t
        b_ += spots[i, 9] * t
    return r_, g_, b_, samples


@numba.njit(**NJIT_INLINE)
def _add_spots(e_r, e_g, e_b, cr, cg, cb, px, py, pz, dx, dy, dz, shading, g, spots, tris, light_dt, skip, grids, bvh,
               hits, stack, samples):
    """A tree sample's scattered light (e, its colour c) plus the local lights' (spot_light)."""
    l_r, l_g, l_b, ns = spot_light(px, py, pz, dx, dy, dz, shading, g, 0.0, 0.0, 0.0, False, spots, tris, light_dt,
                                   skip, grids, bvh, hits, stack)
    return e_r + cr * l_r, e_g + cg * l_g, e_b + cb * l_b, samples + ns


@numba.njit(**NJIT_INLINE)
def tree_sample(x, y, z, nx, ny, nz, skip, occ, o_off, by, bz, rgba, base, light, l_off, nch, ph, gdx, gdy, gdz):
    """One camera-ray sample of a tree at grid point (x, y, z), which lies in
    the grid's box: (density, albedo r, g, b, phase * transmittance to the
    sun, dome visibility r g b), or density -1 when the point's occupancy block is
    empty (skip). ph: the sun's phase value; (gdx, gdy, gdz) = g d, the
    asymmetry times the camera ray's direction, for the dome's first-order
    term."""
    i, j, kk, fx, fy, fz = cell_inside(nx, ny, nz, x, y, z)
    if skip and cell_empty(occ, o_off, by, bz, i, j, kk):
        return -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    q = (i * ny + j) * nz + kk
    rho, cr, cg, cb = gather4(rgba, 4 * (base + q), nz, ny * nz, fx, fy, fz)
    if rho <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if nch == 2:
        tau, vs = gather2(light, l_off + 2 * q, nz, ny * nz, fx, fy, fz)
    elif nch == 4 or nch == 13:
        # a textured dome: its light per colour (+ first moments per colour)
        b = l_off + nch * q
        tau = gather(light, b, nch, 0, nz, ny * nz, fx, fy, fz)
        v_r = gather(light, b, nch, 1, nz, ny * nz, fx, fy, fz)
        v_g = gather(light, b, nch, 2, nz, ny * nz, fx, fy, fz)
        v_b = gather(light, b, nch, 3, nz, ny * nz, fx, fy, fz)
        if nch == 13 and (gdx != 0.0 or gdy != 0.0 or gdz != 0.0):
            v_r = max(0.0, v_r + gdx * gather(light, b, nch, 4, nz, ny * nz, fx, fy, fz)
                      + gdy * gather(light, b, nch, 5, nz, ny * nz, fx, fy, fz)
                      + gdz * gather(light, b, nch, 6, nz, ny * nz, fx, fy, fz))
            v_g = max(0.0, v_g + gdx * gather(light, b, nch, 7, nz, ny * nz, fx, fy, fz)
                      + gdy * gather(light, b, nch, 8, nz, ny * nz, fx, fy, fz)
                      + gdz * gather(light, b, nch, 9, nz, ny * nz, fx, fy, fz))
            v_b = max(0.0, v_b + gdx * gather(light, b, nch, 10, nz, ny * nz, fx, fy, fz)
                      + gdy * gather(light, b, nch, 11, nz, ny * nz, fx, fy, fz)
                      + gdz * gather(light, b, nch, 12, nz, ny * nz, fx, fy, fz))
        return rho, cr, cg, cb, ph * math.exp(-tau), v_r, v_g, v_b
    else:
        b = l_off + nch * q
        tau = gather(light, b, nch, 0, nz, ny * nz, fx, fy, fz)
        vs = gather(light, b, nch, 1, nz, ny * nz, fx, fy, fz)
        if gdx != 0.0 or gdy != 0.0 or gdz != 0.0:
            vs += (gdx * gather(light, b, nch, 2, nz, ny * nz, fx, fy, fz)
                   + gdy * gather(light, b, nch, 3, nz, ny * nz, fx, fy, fz)
                   + gdz * gather(light, b, nch, 4, nz, ny * nz, fx, fy, fz))
            vs = max(vs, 0.0)
    return rho, cr, cg, cb, ph * math.exp(-tau), vs, vs, vs


@numba.njit(**NJIT_INLINE)
def scattered(cr, cg, cb, ts, v_r, v_g, v_b, sun_irr, sky_rad):
    """Light scattered towards the camera per unit optical depth: the albedo
    times (phase * sun irradiance * transmittance + dome radiance * visibility)
    (a textured dome: sky_rad is 1, the visibility its light)."""
    return (cr * (sun_irr[0] * ts + sky_rad[0] * v_r), cg * (sun_irr[1] * ts + sky_rad[1] * v_g),
            cb * (sun_irr[2] * ts + sky_rad[2] * v_b))


@numba.njit(**NJIT_INLINE)
def composite(T, tau, e_r, e_g, e_b, t, cos_f, half, depth_mode, nseg, seg_t, seg_T, seg_tau, lr, lg, lb, za, zw):
    """Front to back, one ray segment centred at t of optical depth tau that
    emits (e_r, e_g, e_b) per unit optical depth: its light T (1 - exp(-tau)) e
    and opacity-weighted camera depth are added; with depth_mode 1 the segment
    is recorded for the half-opacity depth. Returns (T after it, lr, lg, lb, za,
    zw, nseg)."""
    a = 1.0 - math.exp(-tau)
    w = T * a
    if depth_mode == 1 and T > 0.5:
        # the half-opacity depth lies where T is still above 1/2: later segments are never read
        if nseg < seg_t.shape[0]:
            seg_t[nseg] = t - half
            seg_T[nseg] = T
            seg_tau[nseg] = tau
        nseg += 1       # counted beyond the buffer too: the caller reports an overflow
    return (T * (1.0 - a), lr + w * e_r, lg + w * e_g, lb + w * e_b, za + w * t * cos_f, zw + w, nseg)


@numba.njit(**NJIT_INLINE)
def sort_hits(n, inst, t0, t1, g):
    """Insertion sort of the first n ray-tree hits by entry t0 (n is small)."""
    for a in range(1, n):
        b = a
        while b > 0 and t0[b - 1] > t0[b]:
            inst[b - 1], inst[b] = inst[b], inst[b - 1]
            t0[b - 1], t0[b] = t0[b], t0[b - 1]
            t1[b - 1], t1[b] = t1[b], t1[b - 1]
            for c in range(g.shape[1]):
                g[b - 1, c], g[b, c] = g[b, c], g[b - 1, c]
            b -= 1


@numba.njit(**NJIT_INLINE)
def _march_ray(scene, r, row, col, sub, ox, oy, oz, dx, dy, dz, cos_f, t_near, t_surf, tri):
    """The trees along one camera ray of render_volume (which see), in front of
    the surface at t_surf: trace.trace_tile's per-ray function."""
    march, grids, looks, bvh, lights, film, scratch = scene
    _, _, dt, light_dt, skip, exact_t, min_transmittance, depth_mode, depth_origin, _, sky_dirs, \
        sky_tris, exact_sky_t, sky_rotate, _, drawn, spots, dome_share = march
    n_spots = spots.shape[0]
    split = dome_share.shape[0] > 0
    masked = drawn.shape[0] > 0
    _, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off, occ_dims, inst_proto, w2l = grids
    rgba, light, light_off, nch, shading, aniso = looks
    sun_dir, sun_irr, sky_rad, env_on, env_frame, env_sky = (lights.sun_dir, lights.sun_irradiance, lights.sky_radiance,
                                                             lights.env_on, lights.env_frame, lights.env_sky)
    deep_cap, deep_s, deep_n = film.deep_cap, film.deep_s, film.deep_n
    hits, stack, hit_inst, hit_t0, hit_t1, hit_ray, seg_t, seg_T, seg_tau = scratch
    samples = 0
    overflow = False
    n = candidates(ox, oy, oz, dx, dy, dz, t_near, t_surf, bvh, hits, stack)
    nh = 0
    tstart, tstop = 1e30, -1e30
    for h in range(n):
        inst = hits[h]
        if masked and drawn[inst] == 0:
            continue        # not drawn by this pass (another form draws it); still casts light
        p = inst_proto[inst]
        g0x, g0y, g0z, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing,
                                                      ox, oy, oz, dx, dy, dz)
        bx = proto_box[p]
        igx, igy, igz = reciprocal(gdx), reciprocal(gdy), reciprocal(gdz)
        t0, t1 = ray_box_rcp(g0x, g0y, g0z, igx, igy, igz, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5],
                             t_near, t_surf)
        if t0 >= t1:
            continue
        hit_inst[nh] = inst
        hit_t0[nh], hit_t1[nh] = t0, t1
        hit_ray[nh, 0], hit_ray[nh, 1], hit_ray[nh, 2] = g0x, g0y, g0z
        hit_ray[nh, 3], hit_ray[nh, 4], hit_ray[nh, 5] = gdx, gdy, gdz
        hit_ray[nh, 6] = gamma[p] * dlen
        hit_ray[nh, 7] = phase(shading[p], aniso[p], dx * sun_dir[0] + dy * sun_dir[1] + dz * sun_dir[2])
        hit_ray[nh, 8], hit_ray[nh, 9], hit_ray[nh, 10] = igx, igy, igz
        ga = aniso[p] if shading[p] == 1 else 0.0
        hit_ray[nh, 11], hit_ray[nh, 12], hit_ray[nh, 13] = ga * dx, ga * dy, ga * dz
        tstart = min(tstart, t0)
        tstop = max(tstop, t1)
        nh += 1
    sort_hits(nh, hit_inst, hit_t0, hit_t1, hit_ray)
    T = 1.0
    lr, lg, lb, za, zw = 0.0, 0.0, 0.0, 0.0, 0.0
    dr, dg, db = 0.0, 0.0, 0.0     # the dome's share of lr, lg, lb (split)
    k = 0
    nseg = 0
    half = 0.5 * dt
    # hits sorted by entry: [lo, hi) holds every tree the segment can
    # overlap (hi: entered; lo: the first not yet left), so a segment
    # visits the trees around it, not every tree on the ray
    lo, hi = 0, 0
    while nh > 0:
        t = tstart + (k + 0.5) * dt
        if t - half >= tstop or T < min_transmittance:
            break
        while hi < nh and hit_t0[hi] < t + half:
            hi += 1
        while lo < hi and hit_t1[lo] <= t - half:
            lo += 1
        lim = -1e30
        if hi - lo == 1:
            lim = min(hit_t1[lo], hit_t0[hi]) if hi < nh else hit_t1[lo]
        if t + half <= lim and t - half >= hit_t0[lo]:
            # the common case: segments wholly inside one tree and
            # no other; the same sums as below, with the tree's
            # constants held and no window to keep
            h = lo
            inst = hit_inst[h]
            p = inst_proto[inst]
            nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
            o_off, by, bz = occ_off[p], occ_dims[p, 1], occ_dims[p, 2]
            base, l_off = proto_off[p], light_off[inst]
            g0x, g0y, g0z, gdx, gdy, gdz = hit_ray[h, 0], hit_ray[h, 1], hit_ray[h, 2], hit_ray[h, 3], hit_ray[h, 4], hit_ray[h, 5]
            g_len, ph = hit_ray[h, 6], hit_ray[h, 7]
            while T >= min_transmittance:
                t = tstart + (k + 0.5) * dt
                if t + half > lim:
                    break
                tm = 0.5 * ((t - half) + (t + half))   # as the loop below rounds it
                x, y, z = g0x + tm * gdx, g0y + tm * gdy, g0z + tm * gdz
                rho, cr, cg, cb, ts, v_r, v_g, v_b = tree_sample(x, y, z, nx, ny, nz, skip, occ, o_off, by,
                                                      bz, rgba, base, light, l_off, nch, ph,
                                                      hit_ray[h, 11], hit_ray[h, 12], hit_ray[h, 13])
                if rho < 0.0:
                    next_t = min(lim, tm + block_exit(x, y, z, gdx, gdy, gdz, hit_ray[h, 8],
                                                      hit_ray[h, 9], hit_ray[h, 10]))
                    k = max(k + 1, int(math.floor((next_t - tstart) / dt)))
                    continue
                samples += 1
                if rho > 0.0 and T > exact_t:
                    tau_s, ns = world_tau(ox + tm * dx, oy + tm * dy, oz + tm * dz, sun_dir[0],
                    sun_dir[1], sun_dir[2], 1e30, light_dt, skip, grids, bvh, hits, stack)
                    ts = ph * math.exp(-tau_s)
                    samples += ns
                if rho > 0.0 and T > exact_sky_t:
                    v_r, v_g, v_b, ns = dome_seen(
                        ox + tm * dx, oy + tm * dy, oz + tm * dz, dx, dy, dz, shading[p], aniso[p],
                        sky_dirs, sky_seed(sky_rotate, row, col, sub, k), env_on,
                        env_frame, env_sky, sky_tris, light_dt, skip, grids, bvh, hits, stack)
                    samples += ns
                e_r, e_g, e_b = scattered(cr, cg, cb, ts, v_r, v_g, v_b, sun_irr, sky_rad)
                if n_spots > 0 and rho > 0.0:
                    e_r, e_g, e_b, samples = _add_spots(e_r, e_g, e_b, cr, cg, cb, ox + tm * dx, oy + tm * dy,
                        oz + tm * dz, dx, dy, dz, shading[p], aniso[p], spots, sky_tris, light_dt, skip,
                        grids, bvh, hits, stack, samples)
                tau = rho * g_len * dt
                if tau > 0.0:
                    if split:
                        # the light the dome alone scatters, composited as lr is (the
                        # same sums as a pass with the sun's irradiance 0)
                        w_d = T * (1.0 - math.exp(-tau))
                        dr += w_d * (cr * (sky_rad[0] * v_r))
                        dg += w_d * (cg * (sky_rad[1] * v_g))
                        db += w_d * (cb * (sky_rad[2] * v_b))
                    T, lr, lg, lb, za, zw, nseg = composite(
                        T, tau, e_r, e_g, e_b, t, cos_f, half, depth_mode, nseg, seg_t, seg_T,
                        seg_tau, lr, lg, lb, za, zw)
                    if deep_cap > 0:
                        a = 1.0 - math.exp(-tau)
                        deep_add(deep_s, deep_n, r, col, deep_cap, (t - half) * cos_f,
                                 (t + half) * cos_f, a * e_r, a * e_g, a * e_b, a)
                k += 1
            continue
        # each tree's share of the segment [t - dt/2, t + dt/2] is
        # integrated exactly by the midpoint rule on its own overlap
        tau, s_r, s_g, s_b = 0.0, 0.0, 0.0, 0.0
        q_r, q_g, q_b = 0.0, 0.0, 0.0
        all_empty = True
        next_t = hit_t0[hi] if hi < nh else tstop
        for h in range(lo, hi):
            a0 = max(t - half, hit_t0[h])
            a1 = min(t + half, hit_t1[h])
            if a1 <= a0:
                continue    # left already
            tm = 0.5 * (a0 + a1)
            inst = hit_inst[h]
            p = inst_proto[inst]
            x = hit_ray[h, 0] + tm * hit_ray[h, 3]
            y = hit_ray[h, 1] + tm * hit_ray[h, 4]
            z = hit_ray[h, 2] + tm * hit_ray[h, 5]
            rho, cr, cg, cb, ts, v_r, v_g, v_b = tree_sample(x, y, z, proto_dims[p, 0], proto_dims[p, 1],
                                                  proto_dims[p, 2], skip, occ, occ_off[p],
                                                  occ_dims[p, 1], occ_dims[p, 2], rgba,
                                                  proto_off[p], light, light_off[inst], nch,
                                                  hit_ray[h, 7], hit_ray[h, 11], hit_ray[h, 12], hit_ray[h, 13])
            if rho < 0.0:
                next_t = min(next_t, tm + block_exit(x, y, z, hit_ray[h, 3], hit_ray[h, 4], hit_ray[h, 5],
                                                         hit_ray[h, 8], hit_ray[h, 9], hit_ray[h, 10]))
                continue
            all_empty = False
            samples += 1
            if rho > 0.0 and T > exact_t:
                tau_s, ns = world_tau(ox + tm * dx, oy + tm * dy, oz + tm * dz, sun_dir[0],
                    sun_dir[1], sun_dir[2], 1e30, light_dt, skip, grids, bvh, hits, stack)
                ts = hit_ray[h, 7] * math.exp(-tau_s)
                samples += ns
            if rho > 0.0 and T > exact_sky_t:
                v_r, v_g, v_b, ns = dome_seen(
                    ox + tm * dx, oy + tm * dy, oz + tm * dz, dx, dy, dz, shading[p], aniso[p],
                    sky_dirs, sky_seed(sky_rotate, row, col, sub, k * 64 + h), env_on,
                    env_frame, env_sky, sky_tris, light_dt, skip, grids, bvh, hits, stack)
                samples += ns
            e_r, e_g, e_b = scattered(cr, cg, cb, ts, v_r, v_g, v_b, sun_irr, sky_rad)
            if n_spots > 0 and rho > 0.0:
                e_r, e_g, e_b, samples = _add_spots(e_r, e_g, e_b, cr, cg, cb, ox + tm * dx, oy + tm * dy,
                    oz + tm * dz, dx, dy, dz, shading[p], aniso[p], spots, sky_tris, light_dt, skip, grids,
                    bvh, hits, stack, samples)
            tj = rho * hit_ray[h, 6] * (a1 - a0)
            s_r += tj * e_r
            s_g += tj * e_g
            s_b += tj * e_b
            if split:
                q_r += tj * (cr * (sky_rad[0] * v_r))
                q_g += tj * (cg * (sky_rad[1] * v_g))
                q_b += tj * (cb * (sky_rad[2] * v_b))
            tau += tj
        if all_empty:
            if skip:
                k = max(k + 1, int(math.floor((next_t - tstart) / dt)))
            else:
                k += 1
            continue
        if tau > 0.0:
            inv = 1.0 / tau
            if split:
                w_d = T * (1.0 - math.exp(-tau))
                dr += w_d * (q_r * inv)
                dg += w_d * (q_g * inv)
                db += w_d * (q_b * inv)
            T, lr, lg, lb, za, zw, nseg = composite(
                T, tau, s_r * inv, s_g * inv, s_b * inv, t, cos_f, half, depth_mode, nseg, seg_t,
                seg_T, seg_tau, lr, lg, lb, za, zw)
            if deep_cap > 0:
                a = (1.0 - math.exp(-tau)) * inv
                deep_add(deep_s, deep_n, r, col, deep_cap, (t - half) * cos_f, (t + half) * cos_f,
                         a * s_r, a * s_g, a * s_b, a * tau)
        k += 1
    if depth_mode == 1:
        # opacity reaches half its final value inside the first segment
        # whose end transmittance is at or below T*; exponential in it
        target = 1.0 - 0.5 * (1.0 - T)
        zhalf = 0.0
        if nseg > seg_t.shape[0]:
            overflow = True
        if T < 1.0:
            for q in range(min(nseg, seg_t.shape[0])):
                t_after = seg_T[q] * math.exp(-seg_tau[q])
                if t_after <= target:
                    x = dt * math.log(seg_T[q] / target) / seg_tau[q]
                    zhalf = seg_t[q] + min(max(x, 0.0), dt) - depth_origin
                    break
        za, zw = zhalf, 1.0
        tri = -1
    return T, lr, lg, lb, za, zw, dr, dg, db, tri, samples, overflow


@numba.njit(**NJIT)
def _surface_light(lit, sun_open, hx, hy, hz, px, py, pz, nx_, ny_, nz_, tri, foot, T, row, col, sub):
    """The trees' part of a surface's light in render_volume (trace.shade_surface's
    surface_light): the sun's transmittance through their optical depth along
    the shadow ray; the surface's cosine-weighted sky visibility, summed over
    sky_surface_k directions (surface_sky_seen) while the camera ray's T is
    above exact_sky_t and the surface has a sky map, else read from the map
    (bilinear, at the hit point h); the local lights (spot_light) through the
    trees and meshes."""
    sky_surface_k, exact_sky_t, sky_rotate, env_on, env_frame, env_map, light_dt, skip, grids, bvh, hits, stack, \
        surfaces, spots, sun_dir, sky_rad = lit
    tris, _, _, tri_group, groups, sky_map = surfaces
    samples = 0
    t_sun = 0.0
    if sun_open:
        tau, ns = world_tau(px, py, pz, sun_dir[0], sun_dir[1], sun_dir[2], 1e30, light_dt, skip, grids, bvh, hits,
                            stack)
        t_sun = math.exp(-tau)
        samples += ns
    sky_k = sky_surface_k if T > exact_sky_t else 0
    if sky_k > 0 and tri_group[tri] >= 0 and (sky_rad[0] > 0.0 or sky_rad[1] > 0.0 or sky_rad[2] > 0.0):
        v_r, v_g, v_b, ns = surface_sky_seen(px, py, pz, nx_, ny_, nz_, sky_k, sky_seed(sky_rotate, row, col, sub, 1 << 40),
                                             env_on, env_frame, env_map, tris, light_dt, skip, grids, bvh, hits, stack)
        samples += ns
    else:
        v_r, v_g, v_b = sky_map_value(hx, hy, hz, tri, foot, tri_group, groups, sky_map)
    l_r, l_g, l_b = 0.0, 0.0, 0.0
    if spots.shape[0] > 0:
        l_r, l_g, l_b, ns = spot_light(px, py, pz, 0.0, 0.0, 0.0, 0, 0.0, nx_, ny_, nz_, True, spots, tris, light_dt,
                                       skip, grids, bvh, hits, stack)
        samples += ns
    return t_sun, v_r, v_g, v_b, l_r, l_g, l_b, samples


@numba.njit(**NJIT_TILE)
def _volume_tile(tile, camera, march, grids, looks, bvh, surfaces, lights, film, tile_samples):
    """One iteration of render_volume's parallel loop (which see): a function of its own,
    so that numba's parfor passes see a loop of one call (benchmarks/compile.py)."""
    camera, march, grids, looks, bvh = borrow(camera), borrow(march), borrow(grids), borrow(looks), borrow(bvh)
    surfaces, lights, film, tile_samples = borrow(surfaces), borrow(lights), borrow(film), borrow(tile_samples)
    hits = hit_buffer(bvh)
    capacity = hits.shape[0]         # a ray meets each tree at most once
    segments = march.segments
    own = (hits, np.empty(STACK, np.int32), np.empty(capacity, np.int32), np.empty(capacity), np.empty(capacity),
           np.empty((capacity, HIT_VALUES)), np.empty(max(1, segments)), np.empty(max(1, segments)),
           np.empty(max(1, segments)))
    scratch = borrow(own)
    lit = (march.sky_surface_k, march.exact_sky_t, march.sky_rotate, lights.env_on, lights.env_frame, lights.env_surf,
           march.light_dt, march.skip, grids, bvh, scratch[0], scratch[1], surfaces, march.spots, lights.sun_dir,
           lights.sky_radiance)
    tris = surfaces.tris
    samples, overflow = trace_tile(tile, camera, march.row0, march.subsamples, march.min_transmittance, _march_ray,
                                   (march, grids, looks, bvh, lights, film, scratch), _surface_light, lit,
                                   (tris, tris, surfaces.tri_mesh, surfaces.mesh_color), lights, film,
                                   march.dome_share)
    keep(own)          # the scratch arrays, read borrowed once a ray, held to here
    tile_samples[tile] = -1 if overflow else samples


@numba.njit(**NJIT_PARALLEL)
def render_volume(camera, march, grids, looks, bvh, surfaces, lights, film, tile_samples):
    """Render image rows row0 .. row0 + len(rgb) of the volume-tree stage into the
    film's rgb (rows, W, 3), alpha and camera depth (rows, W), in TILE x TILE
    tiles; the samples taken per tile go to tile_samples (tile_count(rows, W) long),
    and a ray that needed more depth segments than march.segments holds sets the
    first one to -1 (the caller raises).

    camera (camera.Camera), march (March: rows, subsamples, steps, stopping,
    depth), grids (grid.Grids: the trees' density in the world), looks (Looks:
    colour, the light per voxel, phase), bvh (bvh.Bvh: the trees' boxes),
    surfaces (Surfaces: meshes and their sky maps), lights (camera.Lights),
    film (camera.Film).

    Camera rays through ss x ss sub-pixel centres; every tree along a ray is
    marched together at world step dt so overlapping instances composite
    correctly. Empty occupancy blocks are skipped (skip=True) and a ray stops
    once its transmittance falls below min_transmittance.

    ortho=False: a perspective camera (focal length and apertures in one unit).
    ortho=True: parallel rays along the camera's -Z from a window h_ap x v_ap
    world units wide (the bake's fixed-direction views).
    depth_mode 0: the opacity-weighted mean camera depth (+inf where nothing is
    hit). depth_mode 1 (paper 3.1): the distance along the ray at which the
    opacity reaches half of the pixel's final opacity, minus depth_origin
    (0 where the pixel stays empty); volumes only, meshes ignored.
    exact_t: a camera sample with density seen through more than this
    transmittance casts its own shadow ray to the sun (steps of light_dt, 0:
    exact); the others interpolate the per-voxel optical depth (exact_t > 1:
    all). Likewise exact_sky_t: such a sample sums the dome over sky_dirs
    itself (dome_seen, hidden by sky_tris: the meshes, drawn or not), the
    directions turned at random per sample when sky_rotate >= 0 (its seed); the others
    interpolate the per-voxel visibility. A surface seen through more than
    exact_sky_t sums its sky over sky_surface_k cosine-distributed directions
    (0: reads its sky map). Escaping rays see bg_rad. Light: the sun's irradiance sun_irr (per channel,
    on a plane facing it) and the dome's radiance sky_rad; the per-voxel light
    `light` (nch values a point: the sun's optical depth, then the dome's
    visibility moments, see light_grids) and the surfaces' sky visibility maps
    (tri_group, groups, sky_map: see sky_map_value).
    deep_cap > 0 (one ray a pixel): every segment, the surface and the sky are
    also kept as deep samples in deep_s / deep_n (rows like rgb; deep.py).
    drawn: per instance 1 where camera rays draw it (empty: all); the others
    still shadow and hide the light (the auto method draws them as impostors).
    dome_share (rows like rgb, or 0 rows: off): the trees' colour lit by the dome
    alone, from the same march (what a second pass with the sun's irradiance 0
    would sum, term for term; the bake's sky channel); trees only, no surfaces
    or background.
    """
    n = tile_count(film.rgb.shape[0], camera.width)
    for tile in prange(n):
        _volume_tile(np.int64(tile), camera, march, grids, looks, bvh, surfaces, lights, film, tile_samples)
