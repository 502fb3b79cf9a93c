"""Ray-marching kernels of the reference renderer (paper section 2).

Model: emission-absorption with single scattering of a fixed sun plus sky
light, integrated per segment exactly for piecewise-constant extinction:

    L = sum_k T_k (1 - exp(-tau_k)) * S_k / tau_k  +  T_end * L_background
    tau_k = sum_j sigma_j len_j,   S_k = sum_j sigma_j len_j c_j (phi_j I_sun Ts_j + I_sky Vs_j)

(k: segments of length dt along the ray; j: trees overlapping segment k, each
sampled at the midpoint of its own overlap len_j, so box edges are exact)

sigma_j = gamma_j * rho_j * |d_local| (extinction per world unit along the ray),
Ts and Vs the transmittance towards the sun and towards the zenith, precomputed
per voxel point (the paper's I_s / I). A sample's own segment is counted once,
so the sum converges to the continuous model as dt -> 0 (see docs/method.md).

Layout (see grid.py): every prototype's points start at point proto_off[p]:
`density` alone (shadow rays) and `rgba` interleaving density and colour, 4
values a point (camera rays, one corner computation for all four). Distances
are world units, angles radians.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from . import NJIT, NJIT_PARALLEL
from .bvh import STACK, candidates, ray_box, ray_box_rcp, reciprocal
from .camera import TILE, camera_ray, facing_normal, intersect_meshes, tile_count, tile_pixel
from .grid import block_exit, cell_empty, cell_inside, gather, gather2, gather4, grid_ray

MAX_HITS = 64
TAU_OPAQUE = 14.0      # shadow rays stop past this optical depth (transmittance < 1e-6)
MAX_STEPS = 16384
HG = 11                # per hit: grid origin, direction, gamma |d|, phase, 1 / direction


@numba.njit(inline="always", **NJIT)
def march_density(density, base, nx, ny, nz, gx0, gy0, gz0, gdx, gdy, gdz, t0, t1, dt, skip, occ, occ_off,
                  by, bz, g_len, tau_before):
    """Optical depth of one grid along g0 + t gd over [t0, t1] (t0 < t1): equal
    segments of at most dt, sampled at their midpoints; g_len converts a
    density to extinction per unit t (gamma |d_local|). Returns (tau, samples).

    With skip, a sample whose cell lies in an empty occupancy block is not
    taken (its value is exactly 0: the block's occupancy bounds every corner
    of its cells), and the march stops once tau_before plus the optical depth
    passes TAU_OPAQUE. The block index comes from the cell index the sample
    computes anyway, so skipping costs one L1 read a step: shadow rays are
    short (~20 samples) and jumping whole blocks cost more than it saved."""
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


@numba.njit(**NJIT)
def light_at_first_sample(instances, n, ox, oy, oz, dx, dy, dz, dt, skip, channel, density, proto_off,
                          proto_dims, proto_box, origin, inv_spacing, occ, occ_off, occ_dims, inst_proto, w2l,
                          light, light_off):
    """Transmittance towards a light seen from o along d: the per-voxel light
    (channel 0 sun, 1 zenith) at the first sample with density along the ray,
    which already holds everything between there and the light. 1 if the ray
    meets no density. Returns (transmittance, samples taken)."""
    best_t, best = 1e30, 1.0
    samples = 0
    for h in range(n):
        inst = instances[h]
        p = inst_proto[inst]
        nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
        gx0, gy0, gz0, gdx, gdy, gdz, _ = grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz, dx, dy, dz)
        bx = proto_box[p]
        t0, t1 = ray_box(gx0, gy0, gz0, gdx, gdy, gdz, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5], 0.0, best_t)
        if t0 >= t1:
            continue
        nseg = max(1, int(math.ceil((t1 - t0) / dt)))
        h_dt = (t1 - t0) / nseg
        by, bz = occ_dims[p, 1], occ_dims[p, 2]
        x, y, z = gx0 + (t0 + 0.5 * h_dt) * gdx, gy0 + (t0 + 0.5 * h_dt) * gdy, gz0 + (t0 + 0.5 * h_dt) * gdz
        sx, sy, sz = h_dt * gdx, h_dt * gdy, h_dt * gdz
        for k in range(nseg):
            i, j, kk, fx, fy, fz = cell_inside(nx, ny, nz, x, y, z)
            x += sx
            y += sy
            z += sz
            if skip and cell_empty(occ, occ_off[p], by, bz, i, j, kk):
                continue
            q = (i * ny + j) * nz + kk
            samples += 1
            if gather(density, proto_off[p] + q, 1, 0, nz, ny * nz, fx, fy, fz) > 0.0:
                best_t = t0 + (k + 0.5) * h_dt
                best = gather(light, light_off[inst] + 2 * q, 2, channel, nz, ny * nz, fx, fy, fz)
                break
    return best, samples


@numba.njit(**NJIT_PARALLEL)
def light_grids(points_needed, needed_off, needed_count, to_sun, light_dt, skip,
                density, proto_off, proto_dims, proto_box, gamma, occ, occ_off, occ_dims, inst_proto,
                cast_items, cast_off, cast_count, cast_m, cast_d, light_off, out):
    """Per instance, per needed voxel point: transmittance to the sun (channel 0)
    and to the zenith (channel 1) through the whole forest. out is flat float32,
    interleaved: channel c of a point of instance i at light_off[i] + 2 * point + c.

    cast_items[cast_off[i, c]:][:cast_count[i, c]] lists the instances that can
    shadow instance i along direction c (itself included): fixed per forest and
    sun, so no ray needs the BVH. Entry e of that list carries cast_m[e] (3x4),
    instance i's grid coordinates to the caster's, and cast_d[e] = (the
    direction in the caster's grid coordinates, |direction in its local
    space|, the direction's reciprocals), so a shadow ray from point (ii, jj, kk) costs one 3x4 product per
    caster. Returns the number of trilinear samples taken."""
    n_inst = inst_proto.shape[0]
    total = np.zeros(n_inst, np.int64)
    for i in prange(n_inst):
        p = inst_proto[i]
        ny, nz = proto_dims[p, 1], proto_dims[p, 2]
        for q in range(needed_count[p]):
            flat = points_needed[needed_off[p] + q]
            ii = float(flat // (ny * nz))
            jj = float((flat // nz) % ny)
            kk = float(flat % nz)
            for c in range(2):
                tau = 0.0
                e0 = cast_off[i, c]
                for e in range(e0, e0 + cast_count[i, c]):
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
                    total[i] += ns
                    if skip and tau > TAU_OPAQUE:
                        break
                out[light_off[i] + 2 * flat + c] = math.exp(-tau)
    return total.sum()


@numba.njit(inline="always", **NJIT)
def phase(shading, g, cos_theta):
    """Shading function phi, normalised so the isotropic one is 1 (mean 1 over the sphere)."""
    if shading == 1:
        d = 1.0 + g * g - 2.0 * g * cos_theta
        return (1.0 - g * g) / (d * math.sqrt(d))
    return 1.0


@numba.njit(**NJIT)
def shade_surface(px, py, pz, nx_, ny_, nz_, albedo, sun_dir, sun_rad, sky_rad, light_dt, skip,
                  density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off,
                  occ_dims, inst_proto, w2l, node_lo, node_hi, left, right, start, count, items,
                  hits, stack, tris, light, light_off, out):
    """Lambert surface lit by the sun (shadowed by trees and meshes) and the sky
    (seen through the trees straight up). The trees' transmittance comes from
    their per-voxel light at the first dense sample on the way (the same light
    the volume samples use). Writes rgb into out; returns samples."""
    eps = 1e-4
    ox, oy, oz = px + eps * nx_, py + eps * ny_, pz + eps * nz_
    ndl = nx_ * sun_dir[0] + ny_ * sun_dir[1] + nz_ * sun_dir[2]
    samples = 0
    t_sun = 0.0
    if ndl > 0.0:
        th, hit = intersect_meshes(ox, oy, oz, sun_dir[0], sun_dir[1], sun_dir[2], eps, 1e30, tris)
        if hit < 0:
            n = candidates(ox, oy, oz, sun_dir[0], sun_dir[1], sun_dir[2], 0.0, 1e30, node_lo, node_hi,
                           left, right, start, count, items, hits, stack)
            t_sun, ns = light_at_first_sample(hits, n, ox, oy, oz, sun_dir[0], sun_dir[1], sun_dir[2],
                                              light_dt, skip, 0, density, proto_off, proto_dims, proto_box, origin,
                                              inv_spacing, occ, occ_off, occ_dims, inst_proto, w2l, light,
                                              light_off)
            samples += ns
    th, hit = intersect_meshes(ox, oy, oz, 0.0, 0.0, 1.0, eps, 1e30, tris)
    v_sky = 0.0
    if hit < 0:
        n = candidates(ox, oy, oz, 0.0, 0.0, 1.0, 0.0, 1e30, node_lo, node_hi, left, right, start, count,
                       items, hits, stack)
        v_sky, ns = light_at_first_sample(hits, n, ox, oy, oz, 0.0, 0.0, 1.0, light_dt, skip, 1, density,
                                          proto_off, proto_dims, proto_box, origin, inv_spacing, occ, occ_off, occ_dims,
                                          inst_proto, w2l, light, light_off)
        samples += ns
    for c in range(3):
        out[c] = albedo[c] * (sun_rad[c] * max(ndl, 0.0) * t_sun + sky_rad[c] * v_sky)
    return samples


@numba.njit(inline="always", **NJIT)
def tree_sample(x, y, z, nx, ny, nz, skip, occ, o_off, by, bz, rgba, base, light, l_off, ph, sun_rad, sky_rad):
    """One camera-ray sample of a tree at grid point (x, y, z), which lies in
    the grid's box: (density, emitted r, g, b per unit optical depth), or
    density -1 when the point's occupancy block is empty (skip)."""
    i, j, kk, fx, fy, fz = cell_inside(nx, ny, nz, x, y, z)
    if skip and cell_empty(occ, o_off, by, bz, i, j, kk):
        return -1.0, 0.0, 0.0, 0.0
    q = (i * ny + j) * nz + kk
    rho, cr, cg, cb = gather4(rgba, 4 * (base + q), nz, ny * nz, fx, fy, fz)
    if rho <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    ts, vs = gather2(light, l_off + 2 * q, nz, ny * nz, fx, fy, fz)
    return (rho, cr * (ph * sun_rad[0] * ts + sky_rad[0] * vs), cg * (ph * sun_rad[1] * ts + sky_rad[1] * vs),
            cb * (ph * sun_rad[2] * ts + sky_rad[2] * vs))


@numba.njit(inline="always", **NJIT)
def composite(T, tau, e_r, e_g, e_b, t, cos_f, half, depth_mode, nseg, seg_t, seg_T, seg_tau, lr, lg, lb, za, zw):
    """Front to back, one ray segment centred at t of optical depth tau that
    emits (e_r, e_g, e_b) per unit optical depth: its light T (1 - exp(-tau)) e
    and opacity-weighted camera depth are added; with depth_mode 1 the segment
    is recorded for the half-opacity depth. Returns (T after it, lr, lg, lb, za,
    zw, nseg)."""
    a = 1.0 - math.exp(-tau)
    w = T * a
    if depth_mode == 1 and nseg < MAX_STEPS:
        seg_t[nseg] = t - half
        seg_T[nseg] = T
        seg_tau[nseg] = tau
        nseg += 1
    return (T * (1.0 - a), lr + w * e_r, lg + w * e_g, lb + w * e_b, za + w * t * cos_f, zw + w, nseg)


@numba.njit(inline="always", **NJIT)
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


@numba.njit(**NJIT_PARALLEL)
def render_volume(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height,
                  row0, ss, dt, light_dt, skip, min_transmittance, depth_mode, depth_origin,
                  density, rgba, light, proto_off, proto_npts, proto_dims, proto_box, origin, inv_spacing,
                  gamma, shading, aniso, occ, occ_off, occ_dims, inst_proto, w2l, light_off,
                  node_lo, node_hi, left, right, start, count, items,
                  tris, tri_mesh, mesh_color, sun_dir, sun_rad, sky_rad, bg_rad,
                  rgb, alpha, depth, tile_samples):
    """Render image rows row0 .. row0 + len(rgb) of the volume-tree stage into rgb
    (rows, W, 3), alpha and camera depth (rows, W), in TILE x TILE tiles; the
    samples taken per tile go to tile_samples (tile_count(rows, W) long).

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
    Escaping rays see bg_rad; sky_rad lights the volumes and surfaces.
    """
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    rows = rgb.shape[0]
    for tile in prange(tile_count(rows, width)):
        hits = np.empty(MAX_HITS, np.int32)
        stack = np.empty(STACK, np.int32)
        hinst = np.empty(MAX_HITS, np.int32)
        ht0 = np.empty(MAX_HITS)
        ht1 = np.empty(MAX_HITS)
        hg = np.empty((MAX_HITS, HG))
        surf = np.empty(3)
        seg_t = np.empty(MAX_STEPS)
        seg_T = np.empty(MAX_STEPS)
        seg_tau = np.empty(MAX_STEPS)
        samples = 0
        for pix in range(TILE * TILE):
            r, colx = tile_pixel(tile, pix, width)
            if r >= rows or colx >= width:
                continue
            row = row0 + r
            acc_r, acc_g, acc_b, acc_a, acc_z, acc_zw = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            for sy in range(ss):
                for sx in range(ss):
                    u = (colx + (sx + 0.5) / ss) / width
                    v = (row + (sy + 0.5) / ss) / height
                    ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off,
                                                        v_off, u, v)
                    cos_f = dx * fwdx + dy * fwdy + dz * fwdz
                    # clipping planes are camera depths; t is distance along the ray
                    t_near, t_far = near / cos_f, far / cos_f
                    t_surf, tri = intersect_meshes(ox, oy, oz, dx, dy, dz, t_near, t_far, tris)
                    n = candidates(ox, oy, oz, dx, dy, dz, t_near, t_surf, node_lo, node_hi, left,
                                   right, start, count, items, hits, stack)
                    nh = 0
                    tstart, tstop = 1e30, -1e30
                    for h in range(n):
                        inst = hits[h]
                        p = inst_proto[inst]
                        g0x, g0y, g0z, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing,
                                                                      ox, oy, oz, dx, dy, dz)
                        bx = proto_box[p]
                        igx, igy, igz = reciprocal(gdx), reciprocal(gdy), reciprocal(gdz)
                        t0, t1 = ray_box_rcp(g0x, g0y, g0z, igx, igy, igz, bx[0], bx[1], bx[2], bx[3], bx[4], bx[5],
                                             t_near, t_surf)
                        if t0 >= t1:
                            continue
                        hinst[nh] = inst
                        ht0[nh], ht1[nh] = t0, t1
                        hg[nh, 0], hg[nh, 1], hg[nh, 2] = g0x, g0y, g0z
                        hg[nh, 3], hg[nh, 4], hg[nh, 5] = gdx, gdy, gdz
                        hg[nh, 6] = gamma[p] * dlen
                        hg[nh, 7] = phase(shading[p], aniso[p], dx * sun_dir[0] + dy * sun_dir[1] + dz * sun_dir[2])
                        hg[nh, 8], hg[nh, 9], hg[nh, 10] = igx, igy, igz
                        tstart = min(tstart, t0)
                        tstop = max(tstop, t1)
                        nh += 1
                    sort_hits(nh, hinst, ht0, ht1, hg)
                    T = 1.0
                    lr, lg, lb, za, zw = 0.0, 0.0, 0.0, 0.0, 0.0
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
                        while hi < nh and ht0[hi] < t + half:
                            hi += 1
                        while lo < hi and ht1[lo] <= t - half:
                            lo += 1
                        lim = -1e30
                        if hi - lo == 1:
                            lim = min(ht1[lo], ht0[hi]) if hi < nh else ht1[lo]
                        if t + half <= lim and t - half >= ht0[lo]:
                            # the common case: segments wholly inside one tree and
                            # no other; the same sums as below, with the tree's
                            # constants held and no window to keep
                            h = lo
                            inst = hinst[h]
                            p = inst_proto[inst]
                            nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
                            o_off, by, bz = occ_off[p], occ_dims[p, 1], occ_dims[p, 2]
                            base, l_off = proto_off[p], light_off[inst]
                            g0x, g0y, g0z, gdx, gdy, gdz = hg[h, 0], hg[h, 1], hg[h, 2], hg[h, 3], hg[h, 4], hg[h, 5]
                            g_len, ph = hg[h, 6], hg[h, 7]
                            while T >= min_transmittance:
                                t = tstart + (k + 0.5) * dt
                                if t + half > lim:
                                    break
                                tm = 0.5 * ((t - half) + (t + half))   # as the loop below rounds it
                                x, y, z = g0x + tm * gdx, g0y + tm * gdy, g0z + tm * gdz
                                rho, e_r, e_g, e_b = tree_sample(x, y, z, nx, ny, nz, skip, occ, o_off, by, bz,
                                                                 rgba, base, light, l_off, ph, sun_rad, sky_rad)
                                if rho < 0.0:
                                    next_t = min(lim, tm + block_exit(x, y, z, gdx, gdy, gdz, hg[h, 8],
                                                                      hg[h, 9], hg[h, 10]))
                                    k = max(k + 1, int(math.floor((next_t - tstart) / dt)))
                                    continue
                                samples += 1
                                tau = rho * g_len * dt
                                if tau > 0.0:
                                    T, lr, lg, lb, za, zw, nseg = composite(
                                        T, tau, e_r, e_g, e_b, t, cos_f, half, depth_mode, nseg, seg_t, seg_T,
                                        seg_tau, lr, lg, lb, za, zw)
                                k += 1
                            continue
                        # each tree's share of the segment [t - dt/2, t + dt/2] is
                        # integrated exactly by the midpoint rule on its own overlap
                        tau, s_r, s_g, s_b = 0.0, 0.0, 0.0, 0.0
                        all_empty = True
                        next_t = ht0[hi] if hi < nh else tstop
                        for h in range(lo, hi):
                            a0 = max(t - half, ht0[h])
                            a1 = min(t + half, ht1[h])
                            if a1 <= a0:
                                continue    # left already
                            tm = 0.5 * (a0 + a1)
                            inst = hinst[h]
                            p = inst_proto[inst]
                            x = hg[h, 0] + tm * hg[h, 3]
                            y = hg[h, 1] + tm * hg[h, 4]
                            z = hg[h, 2] + tm * hg[h, 5]
                            rho, e_r, e_g, e_b = tree_sample(x, y, z, proto_dims[p, 0], proto_dims[p, 1],
                                                             proto_dims[p, 2], skip, occ, occ_off[p],
                                                             occ_dims[p, 1], occ_dims[p, 2], rgba, proto_off[p],
                                                             light, light_off[inst], hg[h, 7], sun_rad, sky_rad)
                            if rho < 0.0:
                                next_t = min(next_t, tm + block_exit(x, y, z, hg[h, 3], hg[h, 4], hg[h, 5],
                                                                         hg[h, 8], hg[h, 9], hg[h, 10]))
                                continue
                            all_empty = False
                            samples += 1
                            tj = rho * hg[h, 6] * (a1 - a0)
                            s_r += tj * e_r
                            s_g += tj * e_g
                            s_b += tj * e_b
                            tau += tj
                        if all_empty:
                            if skip:
                                k = max(k + 1, int(math.floor((next_t - tstart) / dt)))
                            else:
                                k += 1
                            continue
                        if tau > 0.0:
                            inv = 1.0 / tau
                            T, lr, lg, lb, za, zw, nseg = composite(
                                T, tau, s_r * inv, s_g * inv, s_b * inv, t, cos_f, half, depth_mode, nseg, seg_t,
                                seg_T, seg_tau, lr, lg, lb, za, zw)
                        k += 1
                    if depth_mode == 1:
                        # opacity reaches half its final value inside the first segment
                        # whose end transmittance is at or below T*; exponential in it
                        target = 1.0 - 0.5 * (1.0 - T)
                        zhalf = 0.0
                        if T < 1.0:
                            for q in range(nseg):
                                t_after = seg_T[q] * math.exp(-seg_tau[q])
                                if t_after <= target:
                                    x = dt * math.log(seg_T[q] / target) / seg_tau[q]
                                    zhalf = seg_t[q] + min(max(x, 0.0), dt) - depth_origin
                                    break
                        za, zw = zhalf, 1.0
                        tri = -1
                    if tri >= 0 and T < min_transmittance:
                        # the trees in front hide the surface: no shadow rays for it
                        za += T * t_surf * cos_f
                        zw += T
                        acc_a += 1.0
                    elif tri >= 0:
                        nnx, nny, nnz = facing_normal(tris, tri, dx, dy, dz)
                        samples += shade_surface(
                            ox + t_surf * dx, oy + t_surf * dy, oz + t_surf * dz, nnx, nny, nnz,
                            mesh_color[tri_mesh[tri]], sun_dir, sun_rad, sky_rad, light_dt, skip,
                            density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma, occ, occ_off,
                            occ_dims, inst_proto, w2l, node_lo, node_hi, left, right, start, count,
                            items, hits, stack, tris, light, light_off, surf)
                        lr += T * surf[0]
                        lg += T * surf[1]
                        lb += T * surf[2]
                        za += T * t_surf * cos_f
                        zw += T
                        acc_a += 1.0
                    else:
                        lr += T * bg_rad[0]
                        lg += T * bg_rad[1]
                        lb += T * bg_rad[2]
                        acc_a += 1.0 - T
                    acc_r += lr
                    acc_g += lg
                    acc_b += lb
                    if zw > 0.0:
                        acc_z += za
                        acc_zw += zw
            inv_n = 1.0 / (ss * ss)
            rgb[r, colx, 0] = acc_r * inv_n
            rgb[r, colx, 1] = acc_g * inv_n
            rgb[r, colx, 2] = acc_b * inv_n
            alpha[r, colx] = acc_a * inv_n
            depth[r, colx] = acc_z / acc_zw if acc_zw > 0.0 else np.inf
        tile_samples[tile] = samples
