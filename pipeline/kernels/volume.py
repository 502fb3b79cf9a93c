"""Ray-marching kernels of the reference renderer (PAPER.md section 2).

Model: emission-absorption with single scattering of a fixed sun plus sky
light, integrated per segment exactly for piecewise-constant extinction:

    L = sum_k T_k (1 - exp(-tau_k)) * S_k / tau_k  +  T_end * L_background
    tau_k = sum_j sigma_j len_j,   S_k = sum_j sigma_j len_j c_j (phi_j I_sun Ts_j + I_sky Vs_j)

(k: segments of length dt along the ray; j: trees overlapping segment k, each
sampled at the midpoint of its own overlap len_j, so box edges are exact)

sigma_j = gamma_j * rho_j * |d_local| (extinction per world unit along the ray),
Ts and Vs the transmittance towards the sun and towards the zenith, precomputed
per voxel point (the paper's I_s / I). A sample's own segment is counted once,
so the sum converges to the continuous model as dt -> 0 (see PAPER.md notes).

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
from .bvh import STACK, candidates, ray_box
from .camera import camera_ray, facing_normal, intersect_meshes  # noqa: F401  (re-exported)
from .grid import BLOCK, block_empty, block_exit, corner, gather, grid_ray, trilinear  # noqa: F401

MAX_HITS = 64
TAU_OPAQUE = 14.0      # shadow rays stop past this optical depth (transmittance < 1e-6)
MAX_STEPS = 16384


@numba.njit(**NJIT)
def optical_depth(ox, oy, oz, dx, dy, dz, tmax, dt, skip,
                  density, proto_off, proto_dims, origin, inv_spacing, gamma,
                  occ, occ_off, occ_dims, inst_proto, w2l,
                  node_lo, node_hi, left, right, start, count, items, hits, stack):
    """Optical depth along o + t d, t in [0, tmax], through every tree instance.

    Each instance's interval is cut into equal segments of at most dt (world
    units) and sampled at their midpoints. Returns (tau, samples taken).
    """
    n = candidates(ox, oy, oz, dx, dy, dz, 0.0, tmax, node_lo, node_hi, left, right, start,
                   count, items, hits, stack)
    return depth_through(hits, n, ox, oy, oz, dx, dy, dz, tmax, dt, skip, density, proto_off, proto_dims,
                         origin, inv_spacing, gamma, occ, occ_off, occ_dims, inst_proto, w2l)


@numba.njit(inline="always", **NJIT)
def next_sample(s, nseg, t0, h_dt, gx0, gy0, gz0, gdx, gdy, gdz, skip, occ, occ_off, bx, by, bz):
    """From segment s on, the first segment whose midpoint lies in a non-empty
    occupancy block (every one when skip is off): (s, t, x, y, z); s == nseg
    when there is none."""
    while s < nseg:
        t = t0 + (s + 0.5) * h_dt
        x, y, z = gx0 + t * gdx, gy0 + t * gdy, gz0 + t * gdz
        if not (skip and block_empty(occ, occ_off, bx, by, bz, x, y, z)):
            return s, t, x, y, z
        # jump to the first midpoint beyond this empty block
        e = block_exit(x, y, z, gdx, gdy, gdz)
        s = max(s + 1, int(math.ceil((t + e - t0) / h_dt - 0.5)))
    return nseg, 0.0, 0.0, 0.0, 0.0


@numba.njit(**NJIT)
def depth_through(instances, n, ox, oy, oz, dx, dy, dz, tmax, dt, skip, density, proto_off, proto_dims,
                  origin, inv_spacing, gamma, occ, occ_off, occ_dims, inst_proto, w2l):
    """Optical depth along o + t d through the first n of the given instances; with skip
    it stops once past TAU_OPAQUE (the transmittance is then below 1e-6)."""
    tau = 0.0
    samples = 0
    for h in range(n):
        inst = instances[h]
        p = inst_proto[inst]
        nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
        gx0, gy0, gz0, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz, dx, dy, dz)
        # the grid's box in grid coordinates is [0, n - 1]
        t0, t1 = ray_box(gx0, gy0, gz0, gdx, gdy, gdz, 0.0, 0.0, 0.0, nx - 1.0, ny - 1.0, nz - 1.0,
                         0.0, tmax)
        if t0 >= t1:
            continue
        nseg = max(1, int(math.ceil((t1 - t0) / dt)))
        h_dt = (t1 - t0) / nseg
        g = gamma[p] * dlen * h_dt
        bx, by, bz = occ_dims[p, 0], occ_dims[p, 1], occ_dims[p, 2]
        s = 0
        acc = 0.0
        while True:
            s, t, x, y, z = next_sample(s, nseg, t0, h_dt, gx0, gy0, gz0, gdx, gdy, gdz, skip, occ, occ_off[p],
                                        bx, by, bz)
            if s >= nseg:
                break
            acc += trilinear(density, proto_off[p], nx, ny, nz, x, y, z)
            samples += 1
            s += 1
            if skip and tau + g * acc > TAU_OPAQUE:
                return tau + g * acc, samples   # exp(-tau) < 1e-6: no light gets through
        tau += g * acc
    return tau, samples


@numba.njit(**NJIT)
def light_at_first_sample(instances, n, ox, oy, oz, dx, dy, dz, dt, skip, channel, density, proto_off,
                          proto_dims, origin, inv_spacing, occ, occ_off, occ_dims, inst_proto, w2l,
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
        t0, t1 = ray_box(gx0, gy0, gz0, gdx, gdy, gdz, 0.0, 0.0, 0.0, nx - 1.0, ny - 1.0, nz - 1.0,
                         0.0, best_t)
        if t0 >= t1:
            continue
        nseg = max(1, int(math.ceil((t1 - t0) / dt)))
        h_dt = (t1 - t0) / nseg
        bx, by, bz = occ_dims[p, 0], occ_dims[p, 1], occ_dims[p, 2]
        s = 0
        while True:
            s, t, x, y, z = next_sample(s, nseg, t0, h_dt, gx0, gy0, gz0, gdx, gdy, gdz, skip, occ, occ_off[p],
                                        bx, by, bz)
            if s >= nseg:
                break
            q, fx, fy, fz = corner(nx, ny, nz, x, y, z)
            samples += 1
            if q >= 0 and gather(density, proto_off[p] + q, 1, 0, nz, ny * nz, fx, fy, fz) > 0.0:
                best_t = t
                best = gather(light, light_off[inst] + 2 * q, 2, channel, nz, ny * nz, fx, fy, fz)
                break
            s += 1
    return best, samples


@numba.njit(**NJIT_PARALLEL)
def light_grids(points_needed, needed_off, needed_count, proto_npts, to_sun, light_dt, skip,
                density, proto_off, proto_dims, origin, spacing, inv_spacing, gamma,
                occ, occ_off, occ_dims, inst_proto, w2l, l2w,
                cast_items, cast_off, cast_count, light_off, out):
    """Per instance, per needed voxel point: transmittance to the sun (channel 0)
    and to the zenith (channel 1) through the whole forest. out is flat float32,
    interleaved: channel c of a point of instance i at light_off[i] + 2 * point + c.
    cast_items[cast_off[i, c]:][:cast_count[i, c]] lists the instances that can
    shadow instance i along direction c (itself included): fixed per forest and
    sun, so no ray needs the BVH. Returns the number of trilinear samples taken."""
    n_inst = inst_proto.shape[0]
    total = np.zeros(n_inst, np.int64)
    up = (0.0, 0.0, 1.0)
    for i in prange(n_inst):
        p = inst_proto[i]
        ny, nz = proto_dims[p, 1], proto_dims[p, 2]
        m = l2w[i]
        for q in range(needed_count[p]):
            flat = points_needed[needed_off[p] + q]
            ii = flat // (ny * nz)
            jj = (flat // nz) % ny
            kk = flat % nz
            lx = origin[p, 0] + ii * spacing[p, 0]
            ly = origin[p, 1] + jj * spacing[p, 1]
            lz = origin[p, 2] + kk * spacing[p, 2]
            wx = m[0, 0] * lx + m[0, 1] * ly + m[0, 2] * lz + m[0, 3]
            wy = m[1, 0] * lx + m[1, 1] * ly + m[1, 2] * lz + m[1, 3]
            wz = m[2, 0] * lx + m[2, 1] * ly + m[2, 2] * lz + m[2, 3]
            for c in range(2):
                if c == 0:
                    dx, dy, dz = to_sun[0], to_sun[1], to_sun[2]
                else:
                    dx, dy, dz = up[0], up[1], up[2]
                casters = cast_items[cast_off[i, c]:]
                tau, ns = depth_through(casters, cast_count[i, c], wx, wy, wz, dx, dy, dz, 1e30, light_dt,
                                        skip, density, proto_off, proto_dims, origin, inv_spacing, gamma,
                                        occ, occ_off, occ_dims, inst_proto, w2l)
                out[light_off[i] + 2 * flat + c] = math.exp(-tau)
                total[i] += ns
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
                  density, proto_off, proto_dims, origin, inv_spacing, gamma, occ, occ_off,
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
                                              light_dt, skip, 0, density, proto_off, proto_dims, origin,
                                              inv_spacing, occ, occ_off, occ_dims, inst_proto, w2l, light,
                                              light_off)
            samples += ns
    th, hit = intersect_meshes(ox, oy, oz, 0.0, 0.0, 1.0, eps, 1e30, tris)
    v_sky = 0.0
    if hit < 0:
        n = candidates(ox, oy, oz, 0.0, 0.0, 1.0, 0.0, 1e30, node_lo, node_hi, left, right, start, count,
                       items, hits, stack)
        v_sky, ns = light_at_first_sample(hits, n, ox, oy, oz, 0.0, 0.0, 1.0, light_dt, skip, 1, density,
                                          proto_off, proto_dims, origin, inv_spacing, occ, occ_off, occ_dims,
                                          inst_proto, w2l, light, light_off)
        samples += ns
    for c in range(3):
        out[c] = albedo[c] * (sun_rad[c] * max(ndl, 0.0) * t_sun + sky_rad[c] * v_sky)
    return samples


@numba.njit(**NJIT_PARALLEL)
def render_volume(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height,
                  row0, ss, dt, light_dt, skip, min_transmittance, depth_mode, depth_origin,
                  density, rgba, light, proto_off, proto_npts, proto_dims, origin, inv_spacing,
                  gamma, shading, aniso, occ, occ_off, occ_dims, inst_proto, w2l, light_off,
                  node_lo, node_hi, left, right, start, count, items,
                  tris, tri_mesh, mesh_color, sun_dir, sun_rad, sky_rad, bg_rad,
                  rgb, alpha, depth, row_samples):
    """Render image rows row0 .. row0 + len(rgb) of the volume-tree stage into rgb
    (rows, W, 3), alpha and camera depth (rows, W).

    Camera rays through ss x ss sub-pixel centres; every tree along a ray is
    marched together at world step dt so overlapping instances composite
    correctly. Empty occupancy blocks are skipped (skip=True) and a ray stops
    once its transmittance falls below min_transmittance.

    ortho=False: a perspective camera (focal length and apertures in one unit).
    ortho=True: parallel rays along the camera's -Z from a window h_ap x v_ap
    world units wide (the bake's fixed-direction views).
    depth_mode 0: the opacity-weighted mean camera depth (+inf where nothing is
    hit). depth_mode 1 (PAPER.md 3.1): the distance along the ray at which the
    opacity reaches half of the pixel's final opacity, minus depth_origin
    (0 where the pixel stays empty); volumes only, meshes ignored.
    Escaping rays see bg_rad; sky_rad lights the volumes and surfaces.
    """
    fwdx, fwdy, fwdz = -cam_to_world[0, 2], -cam_to_world[1, 2], -cam_to_world[2, 2]
    for r in prange(rgb.shape[0]):
        row = row0 + r
        hits = np.empty(MAX_HITS, np.int32)
        stack = np.empty(STACK, np.int32)
        hinst = np.empty(MAX_HITS, np.int32)
        ht0 = np.empty(MAX_HITS)
        ht1 = np.empty(MAX_HITS)
        hg = np.empty((MAX_HITS, 7))
        surf = np.empty(3)
        seg_t = np.empty(MAX_STEPS)
        seg_T = np.empty(MAX_STEPS)
        seg_tau = np.empty(MAX_STEPS)
        samples = 0
        for colx in range(width):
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
                        t0, t1 = ray_box(g0x, g0y, g0z, gdx, gdy, gdz, 0.0, 0.0, 0.0, proto_dims[p, 0] - 1.0,
                                         proto_dims[p, 1] - 1.0, proto_dims[p, 2] - 1.0, t_near, t_surf)
                        if t0 >= t1:
                            continue
                        hinst[nh] = inst
                        ht0[nh], ht1[nh] = t0, t1
                        hg[nh, 0], hg[nh, 1], hg[nh, 2] = g0x, g0y, g0z
                        hg[nh, 3], hg[nh, 4], hg[nh, 5] = gdx, gdy, gdz
                        hg[nh, 6] = dlen
                        tstart = min(tstart, t0)
                        tstop = max(tstop, t1)
                        nh += 1
                    T = 1.0
                    lr, lg, lb, za, zw = 0.0, 0.0, 0.0, 0.0, 0.0
                    k = 0
                    nseg = 0
                    half = 0.5 * dt
                    while nh > 0:
                        t = tstart + (k + 0.5) * dt
                        if t - half >= tstop or T < min_transmittance:
                            break
                        # each tree's share of the segment [t - dt/2, t + dt/2] is
                        # integrated exactly by the midpoint rule on its own overlap
                        tau, s_r, s_g, s_b = 0.0, 0.0, 0.0, 0.0
                        all_empty = True
                        next_t = tstop
                        for h in range(nh):
                            a0 = max(t - half, ht0[h])
                            a1 = min(t + half, ht1[h])
                            if a1 <= a0:
                                if ht0[h] > t:
                                    next_t = min(next_t, ht0[h])
                                continue
                            tm = 0.5 * (a0 + a1)
                            inst = hinst[h]
                            p = inst_proto[inst]
                            x = hg[h, 0] + tm * hg[h, 3]
                            y = hg[h, 1] + tm * hg[h, 4]
                            z = hg[h, 2] + tm * hg[h, 5]
                            nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
                            if skip and block_empty(occ, occ_off[p], occ_dims[p, 0], occ_dims[p, 1],
                                                    occ_dims[p, 2], x, y, z):
                                next_t = min(next_t, tm + block_exit(x, y, z, hg[h, 3], hg[h, 4], hg[h, 5]))
                                continue
                            all_empty = False
                            q, fx, fy, fz = corner(nx, ny, nz, x, y, z)
                            samples += 1
                            if q < 0:
                                continue
                            b4 = 4 * (proto_off[p] + q)
                            rho = gather(rgba, b4, 4, 0, nz, ny * nz, fx, fy, fz)
                            if rho <= 0.0:
                                continue
                            tj = gamma[p] * rho * hg[h, 6] * (a1 - a0)
                            cr = gather(rgba, b4, 4, 1, nz, ny * nz, fx, fy, fz)
                            cg = gather(rgba, b4, 4, 2, nz, ny * nz, fx, fy, fz)
                            cb = gather(rgba, b4, 4, 3, nz, ny * nz, fx, fy, fz)
                            b2 = light_off[inst] + 2 * q
                            ts = gather(light, b2, 2, 0, nz, ny * nz, fx, fy, fz)
                            vs = gather(light, b2, 2, 1, nz, ny * nz, fx, fy, fz)
                            ph = phase(shading[p], aniso[p], dx * sun_dir[0] + dy * sun_dir[1] + dz * sun_dir[2])
                            s_r += tj * cr * (ph * sun_rad[0] * ts + sky_rad[0] * vs)
                            s_g += tj * cg * (ph * sun_rad[1] * ts + sky_rad[1] * vs)
                            s_b += tj * cb * (ph * sun_rad[2] * ts + sky_rad[2] * vs)
                            tau += tj
                        if all_empty:
                            if skip:
                                k = max(k + 1, int(math.floor((next_t - tstart) / dt)))
                            else:
                                k += 1
                            continue
                        if tau > 0.0:
                            a = 1.0 - math.exp(-tau)
                            w = T * a / tau
                            lr += w * s_r
                            lg += w * s_g
                            lb += w * s_b
                            za += T * a * t * cos_f
                            zw += T * a
                            if nseg < MAX_STEPS:
                                seg_t[nseg] = t - half
                                seg_T[nseg] = T
                                seg_tau[nseg] = tau
                                nseg += 1
                            T *= 1.0 - a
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
                    if tri >= 0:
                        nnx, nny, nnz = facing_normal(tris, tri, dx, dy, dz)
                        samples += shade_surface(
                            ox + t_surf * dx, oy + t_surf * dy, oz + t_surf * dz, nnx, nny, nnz,
                            mesh_color[tri_mesh[tri]], sun_dir, sun_rad, sky_rad, light_dt, skip,
                            density, proto_off, proto_dims, origin, inv_spacing, gamma, occ, occ_off,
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
        row_samples[r] = samples
