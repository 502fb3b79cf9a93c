"""Procedural tree volumes: trunk, branches and soft leaf clusters as density,
with a colour (albedo) field of bark and leaves. Deterministic for a seed.

Trees stand on z = 0 with their trunk on the z axis; x and y span
[-width/2, width/2]. Density is dimensionless (0 empty, about 1 for a dense
leaf cluster, more for wood); the schema's sylva:gamma turns it into
extinction per world unit.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# name: (crown shape, crown base / height, crown radius / height, branches,
#        clusters, cluster radius (voxels at 64), leaf rgb, bark rgb)
SPECIES = {
    "oak":     ("ellipsoid", 0.30, 0.46, 14, 60, 4.5, (0.20, 0.38, 0.10), (0.30, 0.22, 0.14)),
    "pine":    ("cone",      0.15, 0.30, 18, 70, 3.0, (0.10, 0.28, 0.12), (0.35, 0.22, 0.12)),
    "poplar":  ("column",    0.18, 0.17, 12, 55, 3.2, (0.30, 0.45, 0.12), (0.45, 0.42, 0.36)),
    "birch":   ("ellipsoid", 0.35, 0.28, 10, 45, 3.2, (0.42, 0.55, 0.16), (0.80, 0.78, 0.72)),
    "maple":   ("sphere",    0.35, 0.44, 12, 55, 4.0, (0.62, 0.30, 0.08), (0.32, 0.24, 0.18)),
    "spruce":  ("cone",      0.08, 0.24, 22, 80, 2.6, (0.06, 0.22, 0.14), (0.28, 0.18, 0.10)),
    "acacia":  ("umbrella",  0.55, 0.50, 9,  45, 4.2, (0.38, 0.44, 0.14), (0.38, 0.28, 0.20)),
    "willow":  ("weeping",   0.30, 0.42, 12, 75, 3.4, (0.36, 0.50, 0.20), (0.36, 0.30, 0.22)),
}
SAMPLE_NAMES = tuple(SPECIES)
MAX_SIZE = 2048          # grid points per axis
BYTES_PER_POINT = 112    # float64 wood, leaf and tint grids, the float32 fields and the writer's copies


@dataclass(frozen=True)
class TreeSpec:
    species: str = "oak"
    seed: int = 0
    dims: tuple[int, int, int] = (64, 64, 64)
    height: float = 10.0  # world units (metres in the sample)
    # a second, finer octave of leaf noise: lattice cells across the grid (0: none). At 48 on a
    # 192^3 grid the crowns break into clumps and gaps about 4 voxels wide, detail a 64^3 grid
    # cannot hold (the detailed forest's trees)
    leaf_detail: int = 0

    @property
    def spacing(self) -> float:
        return self.height / (self.dims[2] - 1)

    @property
    def origin(self) -> tuple[float, float, float]:
        s = self.spacing
        return (-(self.dims[0] - 1) * s / 2, -(self.dims[1] - 1) * s / 2, 0.0)


def _crown_radius(shape: str, t: np.ndarray) -> np.ndarray:
    """Crown radius profile (fraction of the widest) at t in [0, 1] up the crown."""
    t = np.clip(t, 0.0, 1.0)
    if shape == "cone":
        return np.clip(1.05 * (1.0 - t), 0.0, 1.0)
    if shape == "column":
        return np.sqrt(np.clip(1.0 - (2 * t - 1) ** 4, 0.0, 1.0))
    if shape == "umbrella":
        return np.sqrt(np.clip(1.0 - ((t - 0.55) / 0.45) ** 2, 0.0, 1.0)) * (0.4 + 0.6 * t)
    if shape == "weeping":
        return np.sqrt(np.clip(1.0 - (t - 0.6) ** 2 / 0.36, 0.0, 1.0))
    return np.sqrt(np.clip(1.0 - (2 * t - 1) ** 2, 0.0, 1.0))  # sphere / ellipsoid


def _segment_distance(px, py, pz, a, b):
    """Distance from grid points to segment ab, and the parameter along it."""
    ab = b - a
    denom = float(ab @ ab) or 1e-12
    t = ((px - a[0]) * ab[0] + (py - a[1]) * ab[1] + (pz - a[2]) * ab[2]) / denom
    t = np.clip(t, 0.0, 1.0)
    dx = px - (a[0] + t * ab[0])
    dy = py - (a[1] + t * ab[1])
    dz = pz - (a[2] + t * ab[2])
    return np.sqrt(dx * dx + dy * dy + dz * dz), t


def _value_noise(rng, dims, cells):
    """Smooth noise in [0, 1]: a coarse random lattice, trilinearly upsampled."""
    lattice = rng.random((cells + 1,) * 3)
    axes = [np.linspace(0, cells, n) for n in dims]
    i = [np.minimum(a.astype(int), cells - 1) for a in axes]
    f = [a - ii for a, ii in zip(axes, i)]
    out = np.zeros(dims)
    for dx in (0, 1):
        wx = f[0] if dx else 1 - f[0]
        for dy in (0, 1):
            wy = f[1] if dy else 1 - f[1]
            for dz in (0, 1):
                wz = f[2] if dz else 1 - f[2]
                out += (lattice[np.ix_(i[0] + dx, i[1] + dy, i[2] + dz)]
                        * wx[:, None, None] * wy[None, :, None] * wz[None, None, :])
    return out


def _box(center, radius, coords, n):
    """Index slices of the grid points within radius of center along each axis."""
    out = []
    for c, axis, count in zip(center, coords, n):
        lo = np.searchsorted(axis, c - radius)
        hi = np.searchsorted(axis, c + radius, side="right")
        out.append(slice(max(lo, 0), min(hi, count)))
    return tuple(out)


def generate(spec: TreeSpec) -> dict[str, np.ndarray]:
    """Make a tree: {'density': (nx, ny, nz), 'color': (nx, ny, nz, 3)}, float32."""
    if spec.species not in SPECIES:
        raise ValueError(f"unknown species {spec.species!r}; known: {', '.join(SPECIES)}")
    if min(spec.dims) < 8:
        raise ValueError(f"tree dims {spec.dims} too small: at least 8 voxels per axis")
    shape, base_f, radius_f, n_branch, n_cluster, cluster_vox, leaf_rgb, bark_rgb = SPECIES[spec.species]
    rng = np.random.default_rng([spec.seed, sorted(SPECIES).index(spec.species)])
    nx, ny, nz = spec.dims
    s = spec.spacing
    ox, oy, oz = spec.origin
    coords = [ox + s * np.arange(nx), oy + s * np.arange(ny), oz + s * np.arange(nz)]
    H = spec.height
    half_w = min(-ox, -oy)
    crown_base, crown_top = base_f * H, 0.97 * H
    crown_r = min(radius_f * H, 0.95 * half_w)
    res_scale = nz / 64.0

    wood = np.zeros(spec.dims)
    leaf = np.zeros(spec.dims)
    leaf_tint = np.zeros(spec.dims + (3,))

    def add_limb(a, b, r0, r1):
        reach = max(r0, r1) + 1.5 * s
        lo = np.minimum(a, b) - reach
        hi = np.maximum(a, b) + reach
        sl = tuple(slice(np.searchsorted(c, l), np.searchsorted(c, h, side="right"))
                   for c, l, h in zip(coords, lo, hi))
        px, py, pz = np.meshgrid(coords[0][sl[0]], coords[1][sl[1]], coords[2][sl[2]], indexing="ij")
        d, t = _segment_distance(px, py, pz, a, b)
        r = r0 + (r1 - r0) * t
        # a soft edge one voxel wide keeps thin limbs from aliasing
        val = 3.0 * np.clip((r + 0.75 * s - d) / (1.5 * s), 0.0, 1.0)
        wood[sl] = np.maximum(wood[sl], val)

    trunk_top = crown_top * (0.55 if shape in ("umbrella", "sphere", "ellipsoid") else 0.9)
    trunk_r = 0.035 * H
    lean = rng.normal(0, 0.02 * H, 2)
    trunk_end = np.array([lean[0], lean[1], trunk_top])
    add_limb(np.array([0.0, 0.0, 0.0]), trunk_end, trunk_r, 0.45 * trunk_r)

    tips = []
    for k in range(n_branch):
        z0 = crown_base + (trunk_top - crown_base) * (0.1 + 0.9 * rng.random())
        t0 = z0 / trunk_top
        start = np.array([lean[0] * t0, lean[1] * t0, z0])
        phi = 2 * np.pi * (k / n_branch) + rng.normal(0, 0.4)
        prof = _crown_radius(shape, np.array((z0 - crown_base) / (crown_top - crown_base)))
        length = crown_r * (0.55 + 0.4 * rng.random()) * max(float(prof), 0.35)
        rise = {"weeping": -0.15, "cone": 0.1, "column": 0.9, "umbrella": 0.9}.get(shape, 0.45)
        direction = np.array([np.cos(phi), np.sin(phi), rise + rng.normal(0, 0.15)])
        direction /= np.linalg.norm(direction)
        end = start + direction * length
        end[2] = np.clip(end[2], crown_base, crown_top)
        add_limb(start, end, 0.4 * trunk_r, 0.15 * trunk_r)
        tips.append(end)

    # leaf clusters: branch tips, then samples filling the crown envelope
    centers = list(tips)
    while len(centers) < n_cluster + len(tips):
        t = rng.random()
        z = crown_base + t * (crown_top - crown_base)
        rmax = crown_r * float(_crown_radius(shape, np.array(t)))
        rr = rmax * np.sqrt(rng.random()) * (0.55 + 0.45 * rng.random())
        phi = 2 * np.pi * rng.random()
        centers.append(np.array([rr * np.cos(phi), rr * np.sin(phi), z]))
    radius = cluster_vox * s * res_scale / res_scale  # clusters keep their world size
    for c in centers:
        rad = radius * (0.7 + 0.6 * rng.random())
        if shape == "weeping":
            rad_z = rad * 1.8
        else:
            rad_z = rad
        sl = _box(c, 2.5 * max(rad, rad_z), coords, spec.dims)
        px, py, pz = np.meshgrid(coords[0][sl[0]], coords[1][sl[1]], coords[2][sl[2]], indexing="ij")
        q = ((px - c[0]) ** 2 + (py - c[1]) ** 2) / rad ** 2 + (pz - c[2]) ** 2 / rad_z ** 2
        blob = (0.8 + 0.4 * rng.random()) * np.exp(-1.5 * q)
        tint = np.clip(np.asarray(leaf_rgb) * (0.8 + 0.4 * rng.random()) + rng.normal(0, 0.02, 3), 0, 1)
        leaf[sl] += blob
        leaf_tint[sl] += blob[..., None] * tint

    noise = _value_noise(rng, spec.dims, max(4, nz // 6))
    leaf *= np.clip(1.6 * noise - 0.15, 0.0, 1.4)
    if spec.leaf_detail:
        fine = _value_noise(rng, spec.dims, int(spec.leaf_detail))
        leaf *= np.clip(2.2 * fine - 0.55, 0.0, 1.6)
    leaf = np.minimum(leaf, 1.5)
    leaf[leaf < 0.02] = 0.0
    density = np.maximum(wood, 0.0) + leaf
    with np.errstate(invalid="ignore", divide="ignore"):
        tint = np.where(leaf[..., None] > 0, leaf_tint / np.maximum(leaf_tint.sum(-1, keepdims=True), 1e-9)
                        * np.sum(leaf_rgb) , 0.0)
    w = np.clip(wood / 3.0, 0.0, 1.0)[..., None]
    color = w * np.asarray(bark_rgb) + (1 - w) * np.clip(tint, 0.0, 1.0)
    color[density <= 0] = 0.0
    return {"density": density.astype(np.float32), "color": color.astype(np.float32)}


def spec_for(name: str, seed: int = 0, size: int = 64, height: float = 10.0, leaf_detail: int = 0) -> TreeSpec:
    """A tree of one of the SPECIES, cubic grid of `size` points."""
    return replace(TreeSpec(), species=name, seed=seed, dims=(size, size, size), height=height,
                   leaf_detail=int(leaf_detail))
