"""Scene records -> the flat arrays the kernels take (and the per-voxel light).

The light (transmittance to the sun and to the zenith per voxel point of every
instance) depends only on the trees and the fixed sun, not on the camera, so it
is computed once and reused for every frame that has the same forest.
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numpy as np

from .kernels import bvh
from .kernels.grid import BLOCK
from .kernels.volume import light_grids
from .records import Scene


@dataclass
class Forest:
    density: np.ndarray          # density alone, for shadow rays
    rgba: np.ndarray             # density and colour interleaved, 4 floats a point
    proto_off: np.ndarray
    proto_npts: np.ndarray
    proto_dims: np.ndarray
    proto_box: np.ndarray        # (n, 6) lo xyz, hi xyz in grid coordinates: where density can be
    origin: np.ndarray
    spacing: np.ndarray
    inv_spacing: np.ndarray
    gamma: np.ndarray
    shading: np.ndarray
    aniso: np.ndarray
    occ: np.ndarray
    occ_off: np.ndarray
    occ_dims: np.ndarray
    inst_proto: np.ndarray
    w2l: np.ndarray
    l2w: np.ndarray
    bvh: tuple
    min_spacing: float           # smallest voxel edge in world units over instances
    light: np.ndarray | None = None
    light_off: np.ndarray | None = None
    light_seconds: float = 0.0
    light_samples: int = 0


def _block_max(a: np.ndarray, axis: int) -> np.ndarray:
    """Along one axis: the max over each block's points i*BLOCK .. (i+1)*BLOCK
    (inclusive, clipped to the grid); values are >= 0, so zero padding is neutral."""
    n = a.shape[axis]
    nb = max(1, -(-(n - 1) // BLOCK))
    widths = [(0, 0)] * a.ndim
    widths[axis] = (0, nb * BLOCK + 1 - n)
    a = np.pad(a, widths)
    body = np.take(a, np.arange(nb * BLOCK), axis=axis)
    body = body.reshape(a.shape[:axis] + (nb, BLOCK) + a.shape[axis + 1:]).max(axis=axis + 1)
    return np.maximum(body, np.take(a, np.arange(BLOCK, nb * BLOCK + 1, BLOCK), axis=axis))


def occupancy(density: np.ndarray) -> np.ndarray:
    """Largest density each BLOCK^3 cell block can interpolate from (its points, inclusive)."""
    occ = np.asarray(density, np.float32)
    for axis in range(3):
        occ = _block_max(occ, axis)
    return np.ascontiguousarray(occ)


def needed_points(density: np.ndarray) -> np.ndarray:
    """Flat indices of the grid points whose light a camera sample can read.

    A sample with density > 0 lies in a cell with a non-zero corner, and that
    cell's corners all lie within one point of it: the 3x3x3 dilation of the
    non-zero points covers every light value trilinear interpolation needs."""
    nz = density > 0
    need = nz.copy()
    n0, n1, n2 = nz.shape
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            for c in (-1, 0, 1):
                if a or b or c:
                    src = nz[max(a, 0):n0 + min(a, 0), max(b, 0):n1 + min(b, 0), max(c, 0):n2 + min(c, 0)]
                    need[max(-a, 0):n0 + min(-a, 0), max(-b, 0):n1 + min(-b, 0), max(-c, 0):n2 + min(-c, 0)] |= src
    return np.flatnonzero(need).astype(np.int64)


def support_box(density: np.ndarray) -> np.ndarray:
    """(lo xyz, hi xyz) in grid coordinates outside which every trilinear sample
    is exactly 0: one point beyond the non-zero points each way, within the
    grid. Rays and shadow rays are clipped to it, so the empty margins of a
    tree's grid cost nothing. An empty grid gives a single point (no ray
    overlaps it)."""
    nz = np.nonzero(density > 0)
    if not len(nz[0]):
        return np.zeros(6)
    hi_pt = np.asarray(density.shape) - 1
    return np.array([max(0, int(a.min()) - 1) for a in nz] + [min(h, int(a.max()) + 1) for a, h in zip(nz, hi_pt)],
                    np.float64)


def _box_corners(origin, spacing, box, to_world) -> np.ndarray:
    """World corners (8, 3) of a grid-coordinate box of an instance."""
    a = np.asarray(origin) + box[:3] * np.asarray(spacing)
    b = np.asarray(origin) + box[3:] * np.asarray(spacing)
    corners = np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
    return corners @ to_world[:3, :3].T + to_world[:3, 3]


def _world_boxes(scene: Scene, boxes):
    lo, hi = [], []
    for p, m in zip(scene.instances.prototype, scene.instances.to_world):
        g = scene.prototypes[p]
        w = _box_corners(g.origin, g.spacing, boxes[p], m)
        lo.append(w.min(0)), hi.append(w.max(0))
    return np.asarray(lo).reshape(-1, 3), np.asarray(hi).reshape(-1, 3)


def pack(scene: Scene) -> Forest:
    protos = scene.prototypes
    npts = np.array([g.density.size for g in protos], np.int64)
    off = np.concatenate([[0], np.cumsum(npts)[:-1]]).astype(np.int64) if len(protos) else np.zeros(0, np.int64)
    density = np.concatenate([g.density.ravel() for g in protos]) if protos else np.zeros(8, np.float32)
    rgba = (np.concatenate([np.concatenate([g.density[..., None], g.color], axis=-1).ravel() for g in protos])
            if protos else np.zeros(32, np.float32))
    occs = [occupancy(g.density) for g in protos]
    occ_n = np.array([o.size for o in occs], np.int64)
    occ_off = np.concatenate([[0], np.cumsum(occ_n)[:-1]]).astype(np.int64) if protos else np.zeros(0, np.int64)
    inst_l2w = scene.instances.to_world
    w2l = np.linalg.inv(inst_l2w)[:, :3, :] if len(inst_l2w) else np.zeros((0, 3, 4))
    boxes = np.array([support_box(g.density) for g in protos], np.float64).reshape(-1, 6)
    lo, hi = _world_boxes(scene, boxes)
    tree = bvh.build(lo, hi) if len(lo) else bvh.build(np.zeros((1, 3)) + 1e30, np.zeros((1, 3)) + 1e30)
    scales = [np.linalg.norm(m[:3, :3], axis=0).min() * min(protos[p].spacing)
              for p, m in zip(scene.instances.prototype, inst_l2w)]
    return Forest(
        density=np.ascontiguousarray(density, np.float32), rgba=np.ascontiguousarray(rgba, np.float32),
        proto_off=off, proto_npts=npts,
        proto_dims=np.array([g.density.shape for g in protos], np.int64).reshape(-1, 3), proto_box=boxes,
        origin=np.array([g.origin for g in protos], np.float64).reshape(-1, 3),
        spacing=np.array([g.spacing for g in protos], np.float64).reshape(-1, 3),
        inv_spacing=1.0 / np.array([g.spacing for g in protos], np.float64).reshape(-1, 3),
        gamma=np.array([g.gamma for g in protos], np.float64),
        shading=np.array([1 if g.shading == "henyeyGreenstein" else 0 for g in protos], np.int64),
        aniso=np.array([g.anisotropy for g in protos], np.float64),
        occ=np.concatenate([o.ravel() for o in occs]) if occs else np.zeros(1, np.float32),
        occ_off=occ_off, occ_dims=np.array([o.shape for o in occs], np.int64).reshape(-1, 3),
        inst_proto=scene.instances.prototype.astype(np.int64), w2l=np.ascontiguousarray(w2l),
        l2w=np.ascontiguousarray(inst_l2w), bvh=tree,
        min_spacing=float(min(scales)) if scales else 1.0)


def casters(forest: Forest, to_sun: np.ndarray):
    """Per instance and light direction (sun, zenith), the instances whose
    bounding sphere meets the instance's sphere swept towards the light."""
    n = len(forest.inst_proto)
    centres, radii = np.zeros((n, 3)), np.zeros(n)
    for i, p in enumerate(forest.inst_proto):
        w = _box_corners(forest.origin[p], forest.spacing[p], forest.proto_box[p], forest.l2w[i])
        centres[i] = w.mean(axis=0)
        radii[i] = np.linalg.norm(w - centres[i], axis=1).max()
    items, off, count = [], np.zeros((n, 2), np.int64), np.zeros((n, 2), np.int64)
    for c, d in enumerate((to_sun / np.linalg.norm(to_sun), np.array([0.0, 0.0, 1.0]))):
        rel = centres[None, :, :] - centres[:, None, :]          # [i, j] = c_j - c_i
        along = rel @ d
        perp = np.linalg.norm(rel - along[..., None] * d, axis=-1)
        reach = radii[:, None] + radii[None, :]
        hit = (along > -reach) & (perp < reach)
        for i in range(n):
            js = np.flatnonzero(hit[i])
            off[i, c] = len(items)
            count[i, c] = len(js)
            items.extend(js.tolist())
    return np.asarray(items or [0], np.int32), off, count


def caster_transforms(forest: Forest, to_sun: np.ndarray, items, off, count):
    """Per caster-list entry (instance i, direction c, caster j): the 3x4 map
    from i's grid coordinates to j's, and the direction in j's grid
    coordinates with its length in j's local space (the optical depth scale)
    and its reciprocals (1e300 for a zero component) for the slab test."""
    n = len(forest.inst_proto)
    m_out = np.zeros((len(items), 3, 4))
    d_out = np.zeros((len(items), 7))
    dirs = (to_sun / np.linalg.norm(to_sun), np.array([0.0, 0.0, 1.0]))
    for i in range(n):
        p = forest.inst_proto[i]
        a_i = forest.l2w[i][:3, :3] * forest.spacing[p][None, :]          # grid -> world, linear
        b_i = forest.l2w[i][:3, :3] @ forest.origin[p] + forest.l2w[i][:3, 3]
        for c in range(2):
            for e in range(off[i, c], off[i, c] + count[i, c]):
                j = items[e]
                pj = forest.inst_proto[j]
                w = forest.w2l[j]
                s = forest.inv_spacing[pj][:, None]
                m_out[e, :, :3] = s * (w[:, :3] @ a_i)
                m_out[e, :, 3] = s[:, 0] * (w[:, :3] @ b_i + w[:, 3] - forest.origin[pj])
                local = w[:, :3] @ dirs[c]
                d_out[e, :3] = s[:, 0] * local
                d_out[e, 3] = np.linalg.norm(local)
                d_out[e, 4:] = [bvh.reciprocal(g) for g in d_out[e, :3]]
    return m_out, d_out


def light_key(scene: Scene, light_step: float, skip: bool) -> str:
    """Hash of everything the per-voxel light depends on."""
    h = hashlib.sha256()
    for g in scene.prototypes:
        h.update(g.density.tobytes()), h.update(np.asarray(g.origin + g.spacing).tobytes())
        h.update(np.float64(g.gamma).tobytes())
    h.update(scene.instances.prototype.tobytes()), h.update(scene.instances.to_world.tobytes())
    h.update(np.asarray(scene.sun.direction, np.float64).tobytes())
    h.update(np.float64(light_step).tobytes()), h.update(bytes([skip]))
    return h.hexdigest()


def compute_light(forest: Forest, to_sun: np.ndarray, light_dt: float, skip: bool = True) -> None:
    """Fill forest.light: per instance, transmittance to the sun and zenith per voxel point."""
    needed = [needed_points(forest.density[o:o + int(np.prod(dims))].reshape(tuple(dims)))
              for o, dims in zip(forest.proto_off, forest.proto_dims)]
    n_off = np.concatenate([[0], np.cumsum([len(n) for n in needed])[:-1]]).astype(np.int64) if needed else np.zeros(0, np.int64)
    n_cnt = np.array([len(n) for n in needed], np.int64)
    pts = np.concatenate(needed) if needed else np.zeros(1, np.int64)
    per_inst = 2 * forest.proto_npts[forest.inst_proto] if len(forest.inst_proto) else np.zeros(0, np.int64)
    light_off = np.concatenate([[0], np.cumsum(per_inst)[:-1]]).astype(np.int64) if len(per_inst) else np.zeros(0, np.int64)
    out = np.ones(max(1, int(per_inst.sum())), np.float32)
    t0 = time.perf_counter()
    cast_items, cast_off, cast_count = casters(forest, np.asarray(to_sun, np.float64))
    cast_m, cast_d = caster_transforms(forest, np.asarray(to_sun, np.float64), cast_items, cast_off, cast_count)
    samples = light_grids(pts, n_off, n_cnt, np.asarray(to_sun, np.float64), light_dt, skip,
                          forest.density, forest.proto_off, forest.proto_dims, forest.proto_box, forest.gamma,
                          forest.occ,
                          forest.occ_off, forest.occ_dims, forest.inst_proto,
                          cast_items, cast_off, cast_count, cast_m, cast_d, light_off, out) if len(forest.inst_proto) else 0
    forest.light, forest.light_off = out, light_off
    forest.light_seconds = time.perf_counter() - t0
    forest.light_samples = int(samples)
