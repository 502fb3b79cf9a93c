"""Scene records -> the flat arrays the kernels take (and the per-voxel light).

The light (per voxel point of every instance: the optical depth to the sun and
the dome's visibility through the forest and meshes; per surface: its sky
visibility map) depends only on the trees, the meshes and the fixed sun, not on
the camera, so it is computed once and reused for every frame of the forest.

The method in the project's words: docs/method.md, section 1 (the reference's light) and 6a.
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numba
import numpy as np

from sylva.kernels import bvh
from sylva.kernels import dome as dome_kernels
from sylva.kernels.grid import BLOCK, Grids
from sylva.kernels.probe import mark_tiles, surface_tiles
from sylva.kernels.shadowmap import GROUP_COLUMNS
from sylva.kernels.volume import SKY_CHUNK, light_grids, surface_sky
from sylva.scene.records import Scene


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
    nch: int = 2                 # light values a point: sun optical depth, dome s0 (+ s1 xyz with HG)
    tris: np.ndarray = None      # (m, 3, 3) world triangles of the meshes
    tri_mesh: np.ndarray = None
    mesh_color: np.ndarray = None
    tri_group: np.ndarray = None  # per triangle its sky map's plane group, -1: none
    groups: np.ndarray = None     # (g, 17) per plane group and level: kernels/shadowmap.GROUP_COLUMNS
    sky_map: np.ndarray = None    # (texels, 1) float32 cosine-weighted dome visibility of the surfaces; (texels, 3) light of a textured dome
    dome: object = None           # records.Dome of a textured dome, else None
    sky_seconds: float = 0.0
    made: dict = None             # what the last prepare made (render/volume.prepare)
    spheres: tuple = None         # (centres, radii) of the instances' bounding spheres, made once (casters)
    points: dict = None           # per prototype the voxel points its light needs, made once (_light_points)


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


def grids(forest: Forest) -> Grids:
    """The forest's density placed in the world, as the kernels take it."""
    return Grids(forest.density, forest.proto_off, forest.proto_dims, forest.proto_box, forest.origin,
                 forest.inv_spacing, forest.gamma, forest.occ, forest.occ_off, forest.occ_dims, forest.inst_proto,
                 forest.w2l)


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


def sphere_directions(k: int) -> np.ndarray:
    """k directions of equal solid angle over the sphere (spherical Fibonacci)."""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def cosine_directions(k: int) -> np.ndarray:
    """k directions about +Z, each carrying 1/k of the cosine-weighted
    hemisphere (a Fibonacci disc lifted to the hemisphere, Malley's method)."""
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - r * r))], axis=1)


def _spheres(forest: Forest):
    """Every instance's bounding sphere (centres, radii), made once a forest: a
    pass over all its instances, which each light batch's caster lists had
    repeated (16,384 trees: most of the large forest's light time)."""
    if forest.spheres is None:
        n = len(forest.inst_proto)
        centres, radii = np.zeros((n, 3)), np.zeros(n)
        for i, p in enumerate(forest.inst_proto):
            w = _box_corners(forest.origin[p], forest.spacing[p], forest.proto_box[p], forest.l2w[i])
            centres[i] = w.mean(axis=0)
            radii[i] = np.linalg.norm(w - centres[i], axis=1).max()
        forest.spheres = (centres, radii)
    return forest.spheres


def casters(forest: Forest, dirs: np.ndarray, insts=None):
    """Per instance of insts (default: all) and light direction (rows of dirs),
    the instances whose bounding sphere meets the instance's sphere swept along
    the direction: (items, off, count), row k of off and count for insts[k].
    Memory grows with the instances listed times the forest, not the forest
    squared (16,384 trees)."""
    n = len(forest.inst_proto)
    insts = np.arange(n) if insts is None else np.asarray(insts, np.int64)
    centres, radii = _spheres(forest)
    items, off, count = [], np.zeros((len(insts), len(dirs)), np.int64), np.zeros((len(insts), len(dirs)), np.int64)
    for k, i in enumerate(insts):
        rel = centres - centres[i]                          # [j] = c_j - c_i
        reach = radii[i] + radii
        for c, d in enumerate(dirs):
            along = rel @ d
            perp = np.linalg.norm(rel - along[:, None] * d, axis=-1)
            js = np.flatnonzero((along > -reach) & (perp < reach))
            off[k, c] = len(items)
            count[k, c] = len(js)
            items.extend(js.tolist())
    return np.asarray(items or [0], np.int32), off, count


def _grid_to_world(forest: Forest, i: int):
    p = forest.inst_proto[i]
    a = forest.l2w[i][:3, :3] * forest.spacing[p][None, :]          # grid -> world, linear
    b = forest.l2w[i][:3, :3] @ forest.origin[p] + forest.l2w[i][:3, 3]
    return a, b


def caster_transforms(forest: Forest, dirs: np.ndarray, items, off, count, insts=None):
    """Per caster-list entry (instance i = insts[k], direction c, caster j): the
    3x4 map from i's grid coordinates to j's, and the direction in j's grid
    coordinates with its length in j's local space (the optical depth scale)
    and its reciprocals (1e300 for a zero component) for the slab test."""
    insts = np.arange(len(forest.inst_proto)) if insts is None else np.asarray(insts, np.int64)
    m_out = np.zeros((len(items), 3, 4))
    d_out = np.zeros((len(items), 7))
    for k, i in enumerate(insts):
        a_i, b_i = _grid_to_world(forest, i)
        for c in range(len(dirs)):
            e0, e1 = off[k, c], off[k, c] + count[k, c]
            if e1 == e0:
                continue
            js = items[e0:e1]
            pj = forest.inst_proto[js]
            w = forest.w2l[js]                                   # (m, 3, 4)
            s_ = forest.inv_spacing[pj]                          # (m, 3)
            m_out[e0:e1, :, :3] = s_[:, :, None] * np.einsum("mab,bc->mac", w[:, :, :3], a_i)
            m_out[e0:e1, :, 3] = s_ * (np.einsum("mab,b->ma", w[:, :, :3], b_i) + w[:, :, 3] - forest.origin[pj])
            local = np.einsum("mab,b->ma", w[:, :, :3], dirs[c])
            d_out[e0:e1, :3] = s_ * local
            d_out[e0:e1, 3] = np.linalg.norm(local, axis=1)
            g = d_out[e0:e1, :3]
            with np.errstate(divide="ignore"):
                d_out[e0:e1, 4:] = np.where(np.abs(g) > 1e-300, 1.0 / np.where(g == 0, 1.0, g), 1e300)
    return m_out, d_out


def light_key(scene: Scene, light_step: float, skip: bool, sky: tuple = ()) -> str:
    """Hash of everything the per-voxel light and the surfaces' sky maps depend
    on (sky: the dome's sampling settings, empty when there is no dome)."""
    h = hashlib.sha256()
    for g in scene.prototypes:
        h.update(g.density.tobytes()), h.update(np.asarray(g.origin + g.spacing).tobytes())
        h.update(np.float64([g.gamma, g.anisotropy]).tobytes()), h.update(g.shading.encode())
    h.update(scene.instances.prototype.tobytes()), h.update(scene.instances.to_world.tobytes())
    h.update(np.asarray(scene.sun.direction, np.float64).tobytes())
    h.update(np.float64(light_step).tobytes()), h.update(bytes([skip]))
    h.update(repr(tuple(sky)).encode())
    if sky and scene.dome is not None:
        h.update(scene.dome.key.encode())
    if sky:
        for m in scene.meshes:
            h.update(np.ascontiguousarray(m.triangles, np.float64).tobytes())
    return h.hexdigest()


def mesh_arrays(scene: Scene):
    """The scene's meshes as the kernels take them: world triangles (m, 3, 3),
    the mesh of each, the meshes' albedos."""
    if not scene.meshes:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64), np.zeros((1, 3))
    tris = np.ascontiguousarray(np.concatenate([m.triangles for m in scene.meshes]), np.float64)
    owner = np.concatenate([np.full(len(m.triangles), i, np.int64) for i, m in enumerate(scene.meshes)])
    return tris, owner, np.array([m.color for m in scene.meshes], np.float64)


def attach_meshes(forest: Forest, scene: Scene) -> None:
    """The scene's meshes on the forest, with no sky maps yet (visibility 1)."""
    forest.tris, forest.tri_mesh, forest.mesh_color = mesh_arrays(scene)
    forest.tri_group = np.full(len(forest.tris), -1, np.int64)
    forest.groups = np.zeros((1, GROUP_COLUMNS))
    forest.sky_map = np.ones((1, 1), np.float32)
    forest.dome = scene.dome


def _dealt(n: int, chunk: int, threads: int) -> np.ndarray:
    """An order of n items such that a parallel loop over its chunks of `chunk`,
    cut into `threads` contiguous runs, gives each run every threads-th chunk of
    the items as they were (chunk k of the items lands in run k mod threads)."""
    chunks = np.arange((n + chunk - 1) // chunk)
    runs = [chunks[t::max(1, threads)] for t in range(max(1, threads))]
    order = np.concatenate([np.arange(k * chunk, min((k + 1) * chunk, n)) for run in runs for k in run]) \
        if n else np.zeros(0, np.int64)
    return order.astype(np.int64)


def _coarse_points(dims, needed: np.ndarray, stride: int) -> np.ndarray:
    """Flat indices of the lattice points (every stride-th point per axis, and
    the last) at the corners of the lattice cells holding the needed points."""
    dims = np.asarray(dims)
    ijk = np.stack(np.unravel_index(needed, tuple(dims)), axis=1)
    nc = (dims - 2) // stride + 2                              # lattice points per axis, last at n - 1
    c = np.minimum(ijk // stride, nc - 2)
    out = []
    for a in (0, 1):
        for b in (0, 1):
            for d in (0, 1):
                q = np.minimum((c + [a, b, d]) * stride, dims - 1)
                out.append(np.ravel_multi_index(q.T, tuple(dims)))
    return np.unique(np.concatenate(out)).astype(np.int64)


def _upsample_sky(light: np.ndarray, base: int, nch: int, dims, needed: np.ndarray, stride: int) -> None:
    """Fill the dome channels of the needed points trilinearly from the lattice."""
    dims = np.asarray(dims)
    ijk = np.stack(np.unravel_index(needed, tuple(dims)), axis=1)
    nc = (dims - 2) // stride + 2
    c = np.minimum(ijk // stride, nc - 2)
    lo = c * stride
    hi = np.minimum((c + 1) * stride, dims - 1)
    f = (ijk - lo) / (hi - lo)
    vals = np.zeros((len(needed), nch - 1))
    view = light[base:base + nch * int(np.prod(dims))].reshape(-1, nch)
    for a in (0, 1):
        for b in (0, 1):
            for d in (0, 1):
                corner = np.stack([hi[:, 0] if a else lo[:, 0], hi[:, 1] if b else lo[:, 1],
                                   hi[:, 2] if d else lo[:, 2]], axis=1)
                w = ((f[:, 0] if a else 1 - f[:, 0]) * (f[:, 1] if b else 1 - f[:, 1])
                     * (f[:, 2] if d else 1 - f[:, 2]))
                vals += w[:, None] * view[np.ravel_multi_index(corner.T, tuple(dims)), 1:]
    view[needed, 1:] = vals


def light_channels(forest: Forest, sky_directions: int) -> int:
    """Light values a voxel point: the sun's optical depth and the dome's s0 (2);
    with HG prototypes the dome's first moment too (5); under a textured dome
    its light per colour (4, or 13 with HG)."""
    aniso = bool(sky_directions and np.any(forest.shading == 1))
    textured = bool(sky_directions and forest.dome is not None)
    return (13 if aniso else 4) if textured else (5 if aniso else 2)


LIGHT_BATCH_SECONDS = 0.5     # LightPool.add: about this long a kernel call


def _light_points(forest: Forest, stride: int) -> list:
    """Per prototype the flat indices of the voxel points its light is made at:
    the needed points (stride 1), else the lattice points of every stride-th
    point around them (the dome's, sky_stride). Made once a forest and stride:
    each light batch had made them again (8 prototypes of 64^3 points)."""
    if forest.points is None:
        forest.points = {}
    if 1 not in forest.points:
        forest.points[1] = [needed_points(forest.density[o:o + int(np.prod(dims))].reshape(tuple(dims)))
                            for o, dims in zip(forest.proto_off, forest.proto_dims)]
    if stride not in forest.points:
        forest.points[stride] = [_coarse_points(d, n, stride) for d, n in zip(forest.proto_dims, forest.points[1])]
    return forest.points[stride]


def light_block(forest: Forest, insts, to_sun: np.ndarray, light_dt: float, skip: bool = True,
                sky_directions: int = 0, sky_stride: int = 1, sun: bool = True, sky_dt: float | None = None):
    """The per-voxel light of the instances insts (see compute_light): (flat
    float32 values, the offset of each instance's block in it, samples). Each
    instance's light depends on the forest's density alone, not on which other
    instances have light, so blocks made apart equal the forest's made at once."""
    insts = np.asarray(insts, np.int64)
    textured = bool(sky_directions and forest.dome is not None)
    nch = light_channels(forest, sky_directions)
    needed = _light_points(forest, 1)
    per_inst = nch * forest.proto_npts[forest.inst_proto[insts]] if len(insts) else np.zeros(0, np.int64)
    light_off = np.concatenate([[0], np.cumsum(per_inst)[:-1]]).astype(np.int64) if len(per_inst) else np.zeros(0, np.int64)
    out = np.zeros((max(1, int(per_inst.sum())) // nch, nch), np.float32)
    out[:, 1] = 1.0                                             # tau 0, s0 1: unshadowed
    out = out.ravel()
    samples = 0
    if len(insts):
        g2w = np.zeros((len(insts), 3, 4))
        for k, i in enumerate(insts):
            a, b = _grid_to_world(forest, i)
            g2w[k, :, :3], g2w[k, :, 3] = a, b
        tris = forest.tris if forest.tris is not None else np.zeros((0, 3, 3))
        passes = [(np.asarray(to_sun, np.float64).reshape(1, 3) / np.linalg.norm(to_sun), False, needed,
                   light_dt)] if sun else []
        dir_rad = np.zeros((1, 3))
        if textured:
            dir_rad = dome_kernels.radiance_at(forest.dome, int(sky_directions), sphere_directions(int(sky_directions)))
        if sky_directions:
            passes.append((sphere_directions(int(sky_directions)), True,
                           _light_points(forest, int(sky_stride)),
                           light_dt if sky_dt is None else sky_dt))
        for dirs, sky, pts, dt in passes:
            off = np.concatenate([[0], np.cumsum([len(n) for n in pts])[:-1]]).astype(np.int64)
            cnt = np.array([len(n) for n in pts], np.int64)
            flat = np.concatenate(pts) if pts else np.zeros(1, np.int64)
            items, c_off, c_cnt = casters(forest, dirs, insts)
            cast_m, cast_d = caster_transforms(forest, dirs, items, c_off, c_cnt, insts)
            samples += light_grids(insts, flat, off, cnt, np.ascontiguousarray(dirs), dir_rad, sky, nch, dt, skip,
                                   grids(forest), items, c_off, c_cnt, cast_m, cast_d, g2w, tris, light_off, out)
        if sky_directions and sky_stride > 1:
            for k, i in enumerate(insts):
                p = forest.inst_proto[i]
                _upsample_sky(out, int(light_off[k]), nch, forest.proto_dims[p], needed[p], int(sky_stride))
    return out, light_off, int(samples)


def compute_light(forest: Forest, to_sun: np.ndarray, light_dt: float, skip: bool = True, sky_directions: int = 0,
                  sky_stride: int = 1, sun: bool = True, sky_dt: float | None = None) -> None:
    """Fill forest.light for every instance: per instance and needed voxel point, the optical
    depth to the sun (unless not sun: the camera samples then cast their own
    shadow rays) and (sky_directions > 0) the dome's visibility moments
    from that many directions, computed on every sky_stride-th point per axis
    and interpolated between (the dome's light varies slowly). Shadow rays
    march steps of light_dt (0: exact), the dome's of sky_dt (default light_dt).
    A frame's visible instances alone: LightPool."""
    t0 = time.perf_counter()
    forest.nch = light_channels(forest, sky_directions)
    forest.light, forest.light_off, samples = light_block(
        forest, np.arange(len(forest.inst_proto)), to_sun, light_dt, skip, sky_directions, sky_stride, sun, sky_dt)
    forest.light_seconds = time.perf_counter() - t0
    forest.light_samples = samples


class LightPool:
    """A forest's per-voxel light, made for the instances as frames first see
    them (kernels.probe.seen_instances): light_off[i] is instance i's block in
    `light`, -1 while it has none. The arguments are light_block's after insts."""

    def __init__(self, forest: Forest, *light_args):
        n = len(forest.inst_proto)
        self.args = light_args
        self.nch = light_channels(forest, light_args[3] if len(light_args) > 3 else 0)
        self.light_off = np.full(n, -1, np.int64)
        self.light = np.zeros(self.nch, np.float32)
        self.seconds = 0.0
        self.samples = 0

    def have(self) -> np.ndarray:
        return self.light_off >= 0

    def add(self, forest: Forest, insts) -> int:
        """Make the light of insts (those without it); returns how many were made."""
        insts = np.asarray(insts, np.int64)
        insts = insts[self.light_off[insts] < 0]
        if not len(insts):
            return 0
        t0 = time.perf_counter()
        # in batches of about LIGHT_BATCH_SECONDS each (a batch of one instance a kernel thread,
        # then doubled or halved by what the last took, never below a thread's one): between kernel
        # calls Python sees a signal, so SIGTERM stops a long light pass within about a second. The
        # kernel runs a batch's instances in parallel, one a thread, so a batch smaller than the
        # threads leaves cores idle (the large forest's instances, about 1 s each, ran on one of two).
        # The blocks are the same made apart (light_block)
        import numba

        floor = max(1, int(numba.get_num_threads()))
        blocks, base, start, size = [], len(self.light), 0, floor
        while start < len(insts):
            part = insts[start:start + size]
            t1 = time.perf_counter()
            block, offs, samples = light_block(forest, part, *self.args)
            took = time.perf_counter() - t1
            self.light_off[part] = base + offs
            base += len(block)
            blocks.append(block)
            self.samples += samples
            start += len(part)
            size = size * 2 if took < LIGHT_BATCH_SECONDS / 2 else max(floor, size // 2) \
                if took > LIGHT_BATCH_SECONDS * 2 else size
        self.light = np.concatenate([self.light, *blocks])
        self.seconds += time.perf_counter() - t0
        return len(insts)

    def attach(self, forest: Forest) -> None:
        """The pool's light on the forest (instances without light read block 0:
        the probe guarantees no camera sample does)."""
        forest.nch = self.nch
        forest.light, forest.light_off = self.light, np.maximum(self.light_off, 0)
        forest.light_seconds, forest.light_samples = self.seconds, self.samples


def _plane_groups(tris: np.ndarray, tri_mesh: np.ndarray):
    """Triangles of one mesh in one plane share a group: (group per triangle,
    list of (normal facing +Z, offset))."""
    group = np.full(len(tris), -1, np.int64)
    planes = []
    for t in range(len(tris)):
        n = np.cross(tris[t, 1] - tris[t, 0], tris[t, 2] - tris[t, 0])
        ln = np.linalg.norm(n)
        if ln < 1e-14:
            continue
        n = n / ln
        if n[2] < 0 or (n[2] == 0 and (n[1] < 0 or (n[1] == 0 and n[0] < 0))):
            n = -n
        d = float(n @ tris[t, 0])
        for gi, (m, gn, gd) in enumerate(planes):
            if m == tri_mesh[t] and gn @ n > 1 - 1e-9 and abs(gd - d) < 1e-6 * max(1.0, abs(d)):
                group[t] = gi
                break
        else:
            group[t] = len(planes)
            planes.append((int(tri_mesh[t]), n, d))
    return group, planes


def trees_extent(forest: Forest) -> float:
    """The largest edge of one tree instance's world bounding box."""
    ext = 0.0
    for i, p in enumerate(forest.inst_proto):
        w = _box_corners(forest.origin[p], forest.spacing[p], forest.proto_box[p], forest.l2w[i])
        ext = max(ext, float((w.max(0) - w.min(0)).max()))
    return ext


SKY_REACH = 3.0   # the surface sky maps cover the trees' box grown by this many of its largest extents


SKY_TILE = 32      # a surface sky map is made in tiles of this many texels a side, as frames see them
SKY_LEVELS = 12    # at most this many levels a surface sky map, each texel twice the last's

# A surface sky map's dome directions per texel and its texel, in voxels of the finest tree: the
# volume delegate's defaults (map_directions, surface_step) and the impostor's ground. The
# sample forest's frame 41 at 1280x720 with the bake's light: the ground's FLIP against the
# converged reference 0.0345 at 64 directions and 2 voxels, 0.0275 at 128, 0.0237 at 256 (the
# same at 2, 3 and 4 voxels); the map took 5.3 s at 64 / 2, 9.9 s at 256 / 3, 14.6 s at 256 / 2.
# 64 fixed directions alias the crowns' sky shadows into a pattern on the ground.
SURFACE_MAP_DIRECTIONS = 256
SURFACE_MAP_STEP = 3.0
# A far surface reads a coarser level of its sky map (kernels/shadowmap.sky_level), the texel
# spanning up to this many pixels: the impostors' default (the volume's converged reference
# keeps the finest level everywhere).
SURFACE_MAP_PIXELS = 2.0
SKY_MAP_FORM = "levels-1"    # how a map with levels is made and read: in the keys of maps kept beside bakes


def compute_surface_sky(forest: Forest, light_dt: float, skip: bool, directions: int, step: float,
                        reach: float) -> None:
    """Sky visibility maps of the meshes, whole (SkyTiles, every tile), on the forest."""
    tiles = SkyTiles(forest, light_dt, skip, directions, step, reach)
    tiles.fill_all(forest)
    tiles.attach(forest)
    forest.light_samples += tiles.samples


class SkyTiles:
    """Sky visibility maps of the meshes: per plane group of each mesh, a grid
    of `step` world units over the part of the plane within `reach` of the
    trees' bounding box (beyond it the trees hide a negligible part of the
    sky: the map is absent and the visibility 1), the cosine-weighted dome
    visibility of its upper side through the trees and meshes.

    The texels are made in SKY_TILE x SKY_TILE tiles when asked for (ensure:
    the tiles around the points a frame's rays hit; fill_all: all), so a frame
    pays for the ground it sees, not for the forest's whole floor. Texels not
    made yet hold NaN. Each texel depends on the forest alone, so a map made
    tile by tile equals the map made at once.

    pixels > 0: each plane's map has levels, the texel doubled from one to the
    next until one tile covers the plane, and a read takes the level whose
    texel spans `pixels` of its pixels (kernels/shadowmap.sky_level), so a
    frame makes texels for the pixels it has, not for the ground's area. A
    coarser level's texel is the mean over its area (docs/method.md, "The
    ground's sky map in levels")."""

    def __init__(self, forest: Forest, light_dt: float, skip: bool, directions: int, step: float, reach: float,
                 pixels: float = 0.0):
        self.light_dt, self.skip, self.directions = light_dt, skip, int(directions)
        self.pixels = float(pixels)
        self.seconds, self.samples = 0.0, 0
        tris = forest.tris
        group, planes = _plane_groups(tris, forest.tri_mesh)
        self.textured = textured = forest.dome is not None
        self.tri_group = np.full(len(tris), -1, np.int64)
        self.groups = np.zeros((1, GROUP_COLUMNS))
        self.sky_map = np.ones((1, 1), np.float32)
        self.grids = []          # per mapped group and level: (row, o, u, v, a0, nu, nv, offset, normal, step, done tiles)
        self.single = []         # texels made with the first tiles: (index, centre, normal)
        if not planes or not (len(forest.inst_proto) or textured):
            return
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for i, p in enumerate(forest.inst_proto):
            w = _box_corners(forest.origin[p], forest.spacing[p], forest.proto_box[p], forest.l2w[i])
            lo, hi = np.minimum(lo, w.min(0)), np.maximum(hi, w.max(0))
        lo, hi = lo - reach, hi + reach
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        rows = []
        offset = 0
        for gi, (_, n, _d) in enumerate(planes):
            members = np.flatnonzero(group == gi)
            o = tris[members[0], 0]
            u = tris[members[0], 1] - o
            u = u - (u @ n) * n
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            pts = tris[members].reshape(-1, 3) - o
            side = (box - o) @ n
            uv = np.stack([pts @ u, pts @ v], 1)
            buv = np.stack([(box - o) @ u, (box - o) @ v], 1)
            a0 = np.maximum(uv.min(0), buv.min(0))
            a1 = np.minimum(uv.max(0), buv.max(0))
            if not side.min() <= 0.0 <= side.max() or np.any(a1 < a0):
                # beyond the trees' reach: unshadowed by them. A textured dome's light
                # still depends on which way the plane faces: one texel at its middle
                if not textured:
                    continue
                mid = uv.mean(0)
                self.single.append((offset, o + mid[0] * u + mid[1] * v, n))
                self.tri_group[members] = len(rows)
                rows.append(np.concatenate([o, u, v, [mid[0], mid[1], 1.0, 1, 1, offset, 1, 0.0]]))
                offset += 1
                continue
            # levels: the texel doubled from one to the next, until one tile covers the grid
            # (none but the first when no level is chosen by the pixels)
            span = np.ceil((a1 - a0) / step).max() + 1
            levels = 1 if self.pixels <= 0 else min(SKY_LEVELS, 1 + max(0, int(np.ceil(np.log2(span / SKY_TILE)))))
            for level in range(levels):
                st = step * 2.0 ** level
                nu, nv = (np.ceil((a1 - a0) / st).astype(int) + 1)
                done = np.zeros((-(-nu // SKY_TILE), -(-nv // SKY_TILE)), bool)
                self.grids.append((len(rows), o, u, v, a0, int(nu), int(nv), offset, n, st, done))
                if level == 0:
                    self.tri_group[members] = len(rows)
                rows.append(np.concatenate([o, u, v, [a0[0], a0[1], st, nu, nv, offset],
                                            [levels, self.pixels] if level == 0 else [1, 0.0]]))
                offset += nu * nv
        if not rows:
            return
        if textured:
            # the last texel: the light from straight up over everything, for a triangle without a map
            self.single.append((offset, np.array([0.0, 0.0, 1e7]), np.array([0.0, 0.0, 1.0])))
            offset += 1
        self.step = step
        self.groups = np.array(rows, np.float64)
        self.sky_map = np.full((offset, 3 if textured else 1), np.nan, np.float32)

    def tiles_total(self) -> int:
        return int(sum(g[-1].size for g in self.grids))

    def tiles_done(self) -> int:
        return int(sum(g[-1].sum() for g in self.grids))

    def fill_all(self, forest: Forest) -> int:
        return self._make(forest, [np.ones_like(g[-1]) for g in self.grids])

    def _need(self):
        """(flat need per tile, tile_base per group row, tiles along v per group row)."""
        base = np.full(len(self.groups), -1, np.int64)
        nv = np.ones(len(self.groups), np.int64)
        at = 0
        for grid in self.grids:
            base[grid[0]], nv[grid[0]] = at, grid[-1].shape[1]
            at += grid[-1].size
        return np.zeros(max(at, 1), np.bool_), base, nv

    def _wanted(self, need) -> list:
        out, at = [], 0
        for grid in self.grids:
            out.append(need[at:at + grid[-1].size].reshape(grid[-1].shape))
            at += grid[-1].size
        return out

    def ensure(self, forest: Forest, points: np.ndarray, tri_of: np.ndarray, foot=None) -> int:
        """Make the tiles holding the texels a lookup at each point reads (and
        the texel beyond, all round), for points on triangles tri_of (-1: on
        none) seen through pixels foot world units wide (None: the finest
        level). Returns the tiles made."""
        foot = np.zeros(len(points)) if foot is None else np.broadcast_to(np.asarray(foot, np.float64), len(points))
        return self._mark(forest, lambda base, nv, need: mark_tiles(
            np.ascontiguousarray(points, np.float64), np.ascontiguousarray(tri_of, np.int64),
            np.ascontiguousarray(foot), self.tri_group, self.groups, base, nv, SKY_TILE, need))

    def ensure_seen(self, forest: Forest, camera, ss: int) -> int:
        """ensure at the first mesh hit of every camera ray (ss x ss a pixel) of
        camera (kernels.camera.Camera), without keeping the points."""
        return self._mark(forest, lambda base, nv, need: surface_tiles(
            camera, int(ss), forest.tris, self.tri_group, self.groups, base, nv, SKY_TILE, need))

    def _mark(self, forest: Forest, mark) -> int:
        """Make the tiles mark(tile_base, tile_nv, need) sets in need (see _need)."""
        if not self.grids:
            return self._make(forest, [])
        need, base, nv = self._need()
        mark(base, nv, need)
        return self._make(forest, self._wanted(need))

    def _make(self, forest: Forest, want) -> int:
        t0 = time.perf_counter()
        centres, normals, spreads, where, marks = [], [], [], [], []
        if self.single and np.isnan(self.sky_map[self.single[0][0], 0]):
            for index, c, n in self.single:
                centres.append(c[None]), normals.append(n[None]), where.append(np.array([index]))
                spreads.append(np.zeros((1, 6)))
        for grid, need in zip(self.grids, want):
            _row, o, u, v, a0, nu, nv, offset, n, st, done = grid
            # the first level's texel is the value at its centre; a coarser one's the mean over
            # its area, its directions leaving from points spread over the texel (surface_sky)
            spread = np.concatenate([st * u, st * v]) if st > self.step else np.zeros(6)
            for a, b in np.argwhere(need & ~done):
                iu, iv = self._span(grid, a, b)
                uu, vv = np.meshgrid(a0[0] + iu * st, a0[1] + iv * st, indexing="ij")
                centres.append(o + uu.reshape(-1, 1) * u + vv.reshape(-1, 1) * v)
                normals.append(np.broadcast_to(n, (uu.size, 3)))
                spreads.append(np.broadcast_to(spread, (uu.size, 6)))
                where.append(offset + (iu[:, None] * nv + iv[None, :]).ravel())
                marks.append((done, a, b))
        if not centres:
            return 0
        c = np.ascontiguousarray(np.concatenate(centres), np.float64)
        nrm = np.ascontiguousarray(np.concatenate(normals), np.float64)
        spr = np.ascontiguousarray(np.concatenate(spreads), np.float64)
        ids = np.concatenate(where).astype(np.int64)
        out = np.ones((len(c), self.sky_map.shape[1]), np.float32)
        env_frame, env_map = dome_kernels.arrays(forest.dome, self.directions)
        tris = forest.tris
        # the kernel's parallel loop gives each thread one contiguous run of its chunks: texels in
        # the order of their tiles would give one thread the ground under the trees and another
        # the bare ground (one core busy at the end). Dealt out chunk by chunk, the threads' runs
        # mix the two; each texel's value depends on its own point alone, so none changes.
        order = _dealt(len(c), SKY_CHUNK, numba.get_num_threads())
        self.samples += int(surface_sky(c[order], nrm[order], spr[order], ids[order],
                                        cosine_directions(self.directions), self.textured, env_frame, env_map,
                                        self.light_dt, self.skip, grids(forest), forest.bvh, tris, out))
        self.sky_map[ids[order]] = out
        for done, a, b in marks:
            done[a, b] = True
        self.seconds += time.perf_counter() - t0
        return len(marks)

    @staticmethod
    def _span(grid, a: int, b: int):
        """Texel indices along u and v of tile (a, b) of a group's grid."""
        nu, nv = grid[5], grid[6]
        return (np.arange(a * SKY_TILE, min((a + 1) * SKY_TILE, nu)),
                np.arange(b * SKY_TILE, min((b + 1) * SKY_TILE, nv)))

    def _texels(self, grid, a: int, b: int) -> np.ndarray:
        iu, iv = self._span(grid, a, b)
        return grid[7] + (iu[:, None] * grid[6] + iv[None, :]).ravel()

    def export(self) -> dict:
        """The tiles made so far, to keep beside the bakes: (group, tile u, tile v)
        rows, their texels' values in that order, the single texels' values."""
        rows, values = [], []
        for g, grid in enumerate(self.grids):
            for a, b in np.argwhere(grid[-1]):
                rows.append((g, a, b))
                values.append(self.sky_map[self._texels(grid, a, b)])
        single = np.array([i for i, _, _ in self.single], np.int64)
        return {"tiles": np.array(rows, np.int64).reshape(-1, 3), "layout": self.groups,
                "values": np.concatenate(values) if values else np.zeros((0, self.sky_map.shape[1]), np.float32),
                "single": self.sky_map[single] if len(single) else np.zeros((0, self.sky_map.shape[1]), np.float32)}

    def merge(self, kept: dict) -> bool:
        """Take the tiles another job made (export's arrays) when they are of this
        layout; False when they are not (nothing taken)."""
        tiles, values, single = kept["tiles"], kept["values"], kept["single"]
        if kept["layout"].shape != self.groups.shape or not np.array_equal(kept["layout"], self.groups) \
                or values.shape[1:] != self.sky_map.shape[1:] or len(single) not in (0, len(self.single)):
            return False
        spans, at = [], 0
        for g, a, b in tiles:
            if not (0 <= g < len(self.grids) and 0 <= a < self.grids[g][-1].shape[0]
                    and 0 <= b < self.grids[g][-1].shape[1]):
                return False
            idx = self._texels(self.grids[g], a, b)
            spans.append((g, a, b, idx, at))
            at += len(idx)
        if at != len(values):
            return False
        for g, a, b, idx, start in spans:
            self.sky_map[idx] = values[start:start + len(idx)]
            self.grids[g][-1][a, b] = True
        if len(single):
            self.sky_map[[i for i, _, _ in self.single]] = single
        return True

    def attach(self, forest: Forest) -> None:
        forest.tri_group, forest.groups, forest.sky_map = self.tri_group, self.groups, self.sky_map
        forest.sky_seconds = self.seconds
