"""Demand analysis: which fixed directions and which texel size any frame of a
camera path can ask of each tree prototype ("model no more than the scene needs").

Fixed directions sit on a grid of azimuth step AZ and elevation step EL in a
prototype's own frame: node (i, j) looks from azimuth i * AZ and elevation
-90 + j * EL (degrees). A view direction inside cell (i0, j0) blends nodes
i0..i0+1 x j0..j0+1 (paper 3.2); one cell of margin each way covers the
camera's motion between the sampled times. The finest texel any frame needs is
P_s = D_t / D_s (paper 4) with D_s the camera's focal length in pixels,
divided by the forest's LOD target and the instance's scale.

The method in the project's words: docs/method.md, section 2 (the bake's demand).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sylva.errors import InputError
from sylva.scene.records import Scene  # noqa: F401

SUN_TOLERANCE_DEG = 1.0   # instances whose own-frame suns agree this well share a shadow texture


LAYOUTS = ("azel", "octahedral")


def octahedral_encode(v) -> tuple[float, float]:
    """A direction's point (u, w) in [-1, 1]^2 on the octahedral map of the
    sphere (+z at the centre, -z at the four corners, the lower half folded
    out over the diagonals)."""
    x, y, z = (float(c) for c in v)
    s = abs(x) + abs(y) + abs(z)
    if s == 0.0:
        return 0.0, 0.0
    x, y, z = x / s, y / s, z / s
    if z < 0.0:
        x, y = (1.0 - abs(y)) * (1.0 if x >= 0.0 else -1.0), (1.0 - abs(x)) * (1.0 if y >= 0.0 else -1.0)
    return x, y


def octahedral_decode(u: float, w: float) -> np.ndarray:
    """The unit direction at point (u, w) of the octahedral map."""
    z = 1.0 - abs(u) - abs(w)
    if z < 0.0:
        u, w = (1.0 - abs(w)) * (1.0 if u >= 0.0 else -1.0), (1.0 - abs(u)) * (1.0 if w >= 0.0 else -1.0)
    v = np.array([u, w, z], np.float64)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Grid:
    """The fixed directions of a bake. azel (the paper's): node (i, j) looks
    from azimuth i * az_step and elevation -90 + j * el_step; octahedral: an
    octa_size x octa_size grid of nodes over the octahedral map of the sphere,
    node (i, j) at map point (2 i / (n - 1) - 1, 2 j / (n - 1) - 1), spaced
    about 180 / (n - 1) degrees apart everywhere (the azel grid crowds its
    nodes at the poles). Either way a direction blends the four nodes of the
    cell it falls in, bilinearly in the grid's coordinates."""
    az_step: float = 30.0
    el_step: float = 30.0
    layout: str = "azel"
    octa_size: int = 9

    @property
    def octahedral(self) -> bool:
        return self.layout == "octahedral"

    @property
    def n_az(self) -> int:
        if self.octahedral:
            return int(self.octa_size)
        return max(1, int(round(360.0 / self.az_step)))

    @property
    def n_el(self) -> int:
        if self.octahedral:
            return int(self.octa_size)
        return int(round(180.0 / self.el_step)) + 1

    @property
    def spacing_deg(self) -> float:
        """About the angle between neighbouring nodes."""
        return 180.0 / (self.octa_size - 1) if self.octahedral else min(self.az_step, self.el_step)

    def node_direction(self, i: int, j: int) -> tuple[float, float]:
        """(azimuth, elevation) in degrees of node (i, j)."""
        if self.octahedral:
            n = self.octa_size - 1
            return direction_angles(octahedral_decode(2.0 * i / n - 1.0, 2.0 * j / n - 1.0))
        return (i % self.n_az) * self.az_step, -90.0 + j * self.el_step

    def cell_of(self, az: float, el: float) -> tuple[int, int, float, float]:
        """Cell (i0, j0) holding a direction, and the offsets in it: degrees
        (azel) or fractions of the cell (octahedral)."""
        if self.octahedral:
            n = self.octa_size - 1
            a, e = math.radians(az), math.radians(el)
            u, w = octahedral_encode((math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)))
            s, t = (u + 1.0) / 2.0 * n, (w + 1.0) / 2.0 * n
            i0, j0 = min(max(int(math.floor(s)), 0), n - 1), min(max(int(math.floor(t)), 0), n - 1)
            return i0, j0, min(max(s - i0, 0.0), 1.0), min(max(t - j0, 0.0), 1.0)
        a = az % 360.0
        i0 = min(int(a // self.az_step), self.n_az - 1)
        j0 = min(max(int((el + 90.0) // self.el_step), 0), self.n_el - 2)
        return i0, j0, a - i0 * self.az_step, el - (-90.0 + j0 * self.el_step)

    def corners(self, az: float, el: float) -> list:
        """The four nodes around a direction with their bilinear weights:
        [((i, j), w), ...] in the order (i0, j0), (i0, j1), (i1, j0), (i1, j1)."""
        i0, j0, da, de = self.cell_of(az, el)
        if self.octahedral:
            fa, fe = da, de
            i1 = i0 + 1
        else:
            fa, fe = min(max(da / self.az_step, 0.0), 1.0), min(max(de / self.el_step, 0.0), 1.0)
            i1 = (i0 + 1) % self.n_az
        return [((i0, j0), (1 - fa) * (1 - fe)), ((i0, j0 + 1), (1 - fa) * fe), ((i1, j0), fa * (1 - fe)),
                ((i1, j0 + 1), fa * fe)]

    def margin_nodes(self, az: float, el: float, margin: int = 1) -> set:
        """The nodes a direction blends plus `margin` cells around them (the
        camera's motion between sampled times)."""
        i0, j0, _, _ = self.cell_of(az, el)
        if not self.octahedral:
            return {(i % self.n_az, j) for i in range(i0 - margin, i0 + 2 + margin)
                    for j in range(max(0, j0 - margin), min(self.n_el - 1, j0 + 1 + margin) + 1)}
        # around the fold of the map a cell's neighbours lie elsewhere on it: the
        # cells of directions a margin of cells away, every way round
        out = {n for n, _ in self.corners(az, el)}
        a, e = math.radians(az), math.radians(el)
        v = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        ref = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        t1 = np.cross(v, ref)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(v, t1)
        for step in range(1, margin + 1):
            ang = math.radians(self.spacing_deg * step)
            for k in range(16):
                phi = 2.0 * math.pi * k / 16
                d = math.cos(ang) * v + math.sin(ang) * (math.cos(phi) * t1 + math.sin(phi) * t2)
                out.update(n for n, _ in self.corners(*direction_angles(d)))
        return out

    def header(self) -> dict:
        """What an atlas header records of the grid."""
        out = {"grid": [self.az_step, self.el_step]}
        if self.octahedral:
            out.update(layout="octahedral", octahedralSize=int(self.octa_size))
        return out

    def check(self) -> "Grid":
        if self.layout not in LAYOUTS:
            raise InputError(f"sylva:forest:bakeLayout {self.layout!r}: one of {', '.join(LAYOUTS)}")
        if not (isinstance(self.octa_size, int) and 3 <= self.octa_size <= 65):
            raise InputError(f"sylva:forest:octahedralSize {self.octa_size!r}: nodes per side, 3 to 65")
        if self.octahedral:
            return self
        for step, name in ((self.az_step, "azimuth"), (self.el_step, "elevation")):
            if not 0 < step <= 90 or abs(360.0 / self.az_step - round(360.0 / self.az_step)) > 1e-9 \
                    or abs(180.0 / self.el_step - round(180.0 / self.el_step)) > 1e-9:
                raise InputError(f"{name} step {step}: must divide 360 (azimuth) and 180 (elevation), at most 90")
        return self


def direction_angles(v: np.ndarray) -> tuple[float, float]:
    """Azimuth in [0, 360) and elevation in [-90, 90] (degrees) of a vector."""
    n = float(np.linalg.norm(v))
    if n == 0.0:
        return 0.0, 90.0
    x, y, z = v / n
    el = math.degrees(math.asin(max(-1.0, min(1.0, z))))
    az = math.degrees(math.atan2(y, x)) % 360.0 if abs(z) < 1.0 - 1e-12 else 0.0
    return az, el


@dataclass
class PrototypeDemand:
    prototype: int
    asset: str
    nodes: set = field(default_factory=set)      # (i, j) fixed directions to bake
    finest_texel: float = math.inf               # local units
    nearest_distance: float = math.inf           # world units, over visible instances
    visible_instances: set = field(default_factory=set)
    instances: int = 0
    sun_local: np.ndarray | None = None          # mean direction to the sun, own frame
    sun_spread_deg: float = 0.0                  # largest deviation of any instance's sun
    sun_variants: list = field(default_factory=list)   # distinct suns in the own frame (shadow tiles)
    # per other DistantLight direction of the scene (scene.other_suns, in order) its mean
    # direction in the own frame: the bake lights the tree by each alone (a light pass)
    other_sun_locals: list = field(default_factory=list)
    camera_inside: int = 0                       # instance-frames with the camera inside the tree
    too_close: int = 0                           # instance-frames nearer than NEAR_RADII radii
    not_impostor: int = 0                        # visible instance-frames the auto method never draws as one

    def resolution(self, radius: float, supersample: float = 2.0, lo: int = 16, hi: int = 256,
                   min_texel: float = 0.0) -> int:
        """Tile texels across (the tile spans the bounding sphere's diameter); texels
        finer than min_texel (e.g. a voxel) add nothing and are not asked for."""
        texel = max(self.finest_texel, min_texel)
        if not math.isfinite(texel):
            return lo
        n = math.ceil(2.0 * radius / texel * supersample)
        return int(min(hi, max(lo, 8 * math.ceil(n / 8))))


def sun_variants(dirs, tolerance_deg: float = SUN_TOLERANCE_DEG) -> list:
    """Distinct directions (greedy clusters within tolerance), in first-seen order."""
    cos_tol = math.cos(math.radians(tolerance_deg))
    out = []
    for v in dirs:
        if not any(float(v @ u) >= cos_tol for u in out):
            out.append(np.asarray(v, np.float64))
    return out


def frustum_visible(cam, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Bounding spheres (n, 3) and (n,) against the view frustum (conservative): a mask (n,)."""
    w2c = np.linalg.inv(cam.to_world)
    p = np.asarray(centres, np.float64) @ w2c[:3, :3].T + w2c[:3, 3]
    r = np.asarray(radii, np.float64)
    depth = -p[:, 2]
    ok = (depth + r >= cam.near) & (depth - r <= cam.far)
    if cam.orthographic:
        return (ok & (np.abs(p[:, 0] - cam.h_offset) <= 0.5 * cam.h_aperture + r)
                & (np.abs(p[:, 1] - cam.v_offset) <= 0.5 * cam.v_aperture + r))
    for axis, half, off in ((0, 0.5 * cam.h_aperture, cam.h_offset), (1, 0.5 * cam.v_aperture, cam.v_offset)):
        for sign in (1.0, -1.0):
            # plane through the eye and the window edge (sign * half + off, -focal)
            ex, ez = sign * half + off, -cam.focal_length
            n = np.array([-ez * sign, ex * sign])          # outward normal in (coord, z)
            n /= np.linalg.norm(n)
            ok &= n[0] * p[:, axis] + n[1] * p[:, 2] <= r
    return ok


def sphere_visible(cam, centre: np.ndarray, radius: float) -> bool:
    """One bounding sphere against the view frustum."""
    return bool(frustum_visible(cam, np.asarray(centre, np.float64)[None], np.array([radius]))[0])


NEAR_RADII = 2.0   # closer than this many bounding radii, a tree is too close for an impostor
TEXELS_PER_VOXEL = 2.0      # sylva:forest:texelsPerVoxel's default


def texels_per_voxel(forest: dict) -> float:
    """A forest's sylva:forest:texelsPerVoxel (the finest baked tile: texels
    across a voxel of the tree's grid), checked: a positive finite number."""
    value = forest.get("texelsPerVoxel")
    if value is None:
        return TEXELS_PER_VOXEL
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < float(value) < math.inf:
        raise InputError(f"sylva:forest:texelsPerVoxel {value!r}: texels across a voxel, a positive finite number")
    return float(value)


def _placed(first: Scene, instances):
    """Per instance of `instances`, once: (prototype, world-to-local, scale,
    bounding sphere centre and radius in the world, centre in the own frame)."""
    mats = np.asarray(instances.to_world, np.float64).reshape(-1, 4, 4)
    spheres = [first.prototypes[p].bounding_sphere for p in instances.prototype]
    c_local = np.array([c for c, _ in spheres], np.float64).reshape(-1, 3)
    r_local = np.array([r for _, r in spheres], np.float64)
    col_norms = np.linalg.norm(mats[:, :3, :3], axis=1)
    scales = col_norms.min(axis=1) if len(mats) else np.zeros(0)
    radii = r_local * (col_norms.max(axis=1) if len(mats) else np.zeros(0))
    centres = np.einsum("nij,nj->ni", mats[:, :3, :3], c_local) + mats[:, :3, 3]
    w2l = np.linalg.inv(mats) if len(mats) else mats
    return np.asarray(instances.prototype), w2l, scales, centres, radii, c_local


def analyse(first: Scene, cameras, grid: Grid, lod_target: float = 1.0, margin: int = 1,
            instances=None, impostor_steps=None) -> list[PrototypeDemand]:
    """Demand per prototype of the scene's trees seen by each camera record.

    instances: the trees at each camera's time (records.Instances, one per
    camera) for a forest whose trees move; None: the first scene's throughout.
    Trees nearer than NEAR_RADII bounding radii (the paper's blur case, left to
    volume rendering) add directions but do not drive the texel size.
    impostor_steps: for the auto method (auto.plan), per camera per instance
    the finest LOD step it can be drawn at as an impostor (k: the texel
    2^k times coarser), -1 where it never is (a volume, or left out): those
    instance-frames ask for nothing. None: every visible instance at the
    LOD target."""
    out = [PrototypeDemand(p, g.asset or g.prim) for p, g in enumerate(first.prototypes)]
    per_camera = [first.instances] * len(cameras) if instances is None else list(instances)
    sets = {id(i): i for i in [first.instances, *per_camera]}
    suns = (first.sun, *first.other_suns)
    sun_sum = [[np.zeros(3) for _ in suns] for _ in out]
    sun_dirs: list[list[list[np.ndarray]]] = [[[] for _ in suns] for _ in out]
    for k, inst in enumerate(sets.values()):
        for p, m in zip(inst.prototype, inst.to_world):
            lin = np.linalg.inv(m)[:3, :3]
            for s, sun in enumerate(suns):
                local = lin @ sun.direction
                local /= np.linalg.norm(local)
                sun_dirs[p][s].append(local)
                sun_sum[p][s] += local
            if k == 0:                       # the first frame's count
                out[p].instances += 1
    for d, sums, dirs in zip(out, sun_sum, sun_dirs):
        if dirs[0]:
            d.sun_local = sums[0] / np.linalg.norm(sums[0])
            d.sun_spread_deg = max(math.degrees(math.acos(min(1.0, float(v @ d.sun_local)))) for v in dirs[0])
            d.other_sun_locals = [s / np.linalg.norm(s) for s in sums[1:]]
            # shadow tiles for every sun's instances (the key sun's first); the emit takes the nearest
            d.sun_variants = sun_variants([v for per_sun in dirs for v in per_sun])
    placed = {key: _placed(first, inst) for key, inst in sets.items()}
    for c, (cam, inst) in enumerate(zip(cameras, per_camera)):
        protos, w2l, scales, centres, radii, c_local = placed[id(inst)]
        # D_s of paper 4: the distance to the screen in pixels (orthographic:
        # a texel per pixel of the window, at any distance)
        focal_px = cam.focal_length / cam.h_aperture * cam.width
        eye = np.asarray(cam.position, np.float64)
        visible = np.flatnonzero(frustum_visible(cam, centres, radii))
        dists = np.linalg.norm(eye - centres[visible], axis=1)
        local_eyes = np.einsum("nij,j->ni", w2l[visible, :3, :3], eye) + w2l[visible, :3, 3]
        steps = None if impostor_steps is None else impostor_steps[c]
        for n, dist, local_eye in zip(visible, dists, local_eyes):
            d = out[protos[n]]
            radius = float(radii[n])
            dist = float(dist)
            d.visible_instances.add(int(n))
            k = 0 if steps is None else int(steps[n])
            if k < 0:
                d.not_impostor += 1
                continue
            if dist < radius:
                d.camera_inside += 1
            d.nearest_distance = min(d.nearest_distance, dist)
            if cam.orthographic or dist >= NEAR_RADII * radius:
                pixel = cam.h_aperture / cam.width if cam.orthographic else dist / focal_px
                texel_world = pixel / max(lod_target * 0.5 ** k, 1e-6)
                d.finest_texel = min(d.finest_texel, texel_world / float(scales[n]))
            else:
                d.too_close += 1
            d.nodes.update(grid.margin_nodes(*direction_angles(local_eye - c_local[n]), margin))
    return out


def describe(demands: list[PrototypeDemand], grid: Grid, resolution_of) -> str:
    """What --explain prints; resolution_of(demand) gives the tile size to bake."""
    lines = []
    for d in demands:
        res = resolution_of(d)
        lines.append(f"{d.asset}: {d.instances} instances, {len(d.visible_instances)} visible in some frame; "
                     f"{len(d.nodes)} of {grid.n_az * grid.n_el} directions; tile {res}x{res} "
                     f"(finest texel {d.finest_texel:.4g} local units, nearest tree {d.nearest_distance:.3g})")
        els = sorted({j for _, j in d.nodes}) if not grid.octahedral else []
        if grid.octahedral:
            lines.append("    directions (azimuth, elevation): " + ", ".join(
                "({:g}, {:+.1f})".format(*grid.node_direction(i, j)) for i, j in sorted(d.nodes)))
        for j in els:
            azs = sorted(i for i, jj in d.nodes if jj == j)
            lines.append(f"    elevation {grid.node_direction(0, j)[1]:+6.1f}: azimuth "
                         + ", ".join(f"{grid.node_direction(i, j)[0]:g}" for i in azs))
        if d.not_impostor:
            lines.append(f"    auto: {d.not_impostor} instance-frames in view are never impostors (volumes or "
                         "left out): they ask for no direction or texel")
        if d.sun_spread_deg > 15.0:
            lines.append(f"    warning: instances' sun directions spread {d.sun_spread_deg:.1f} degrees in the "
                         "tree's frame; one bake lights them all as the mean")
        if d.sun_variants:
            lines.append(f"    shadow textures: {len(d.sun_variants)} (instances' suns within "
                         f"{SUN_TOLERANCE_DEG:g} degrees share one)")
        if d.too_close:
            lines.append(f"    note: {d.too_close} instance-frames are nearer than {NEAR_RADII:g} bounding radii "
                         f"({d.camera_inside} with the camera inside): too close for an impostor, "
                         "they do not set the texel size")
    return "\n".join(lines)
