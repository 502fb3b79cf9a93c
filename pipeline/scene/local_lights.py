"""UsdLux's local lights (SphereLight, RectLight, DiskLight, CylinderLight) as
the volume renderer takes them: emitting patches (kernels/volume.spot_light).

Each light is cut into small patches, and each patch lights a point as a point
source of the patch's intensity: the midpoint rule for the integral of the
light's radiance over its surface. Patches (SPOT_VALUES numbers each): world
position, world axis, kind, rgb intensity:

- SphereLight: one patch at the centre, kind 0, I = L pi r^2 in every
  direction. Exact for the irradiance of an unoccluded point outside the
  sphere (E = pi L (r / d)^2 facing it), its shadows those of a point.
- RectLight (width x height, in its XY plane, emitting along -Z) and
  DiskLight (radius, the same plane and side): a grid of cells (the disk in
  rings of equal area), kind 1, I = L A_cell max(a . w_out, 0), a = -Z.
- CylinderLight (length along X, radius; its side emits, not its caps):
  pieces along the axis, kind 2, I = L 2 r l_piece sin(a, w_out), the
  projected area of a piece of cylinder seen from w_out.
- A Mesh with MeshLightAPI: its faces (fan-triangulated) emit from their
  front side (the normal by the mesh's orientation, carried to world by the
  inverse transpose), both sides when doubleSided; each triangle cut into s^2
  equal sub-triangles (s enough for CELLS^2 patches a light), kind 1 at each
  centroid, I = L A_sub max(n . w_out, 0). The mesh itself is not drawn (the
  other lights' surfaces are not either), and a bound material's glow does
  not tint it (materialSyncMode: a note).

L is UsdLux's emission (intensity * 2^exposure * color, the blackbody colour
when enabled); inputs:normalize divides it by the light's world surface area.
The light's transform places, turns and scales the patches (areas from the
transformed cell edges). Patches per light: CELLS^2 for a rect, the same
number for a disk, CELLS for a cylinder: the midpoint rule's error falls as
(cell size / distance)^2, about 1% of a rect's irradiance at a distance of
its size (tests/test_local_lights.py against the closed forms).
Not rendered, and said in a note: shaping (cone, focus, IES), texture files
on rect lights, light filters.

A light type is a `Kind` in KINDS: which prims it takes, how it reads their
sizes, its world emitting area (for inputs:normalize) and its patches. The
scene index reads every prim a kind takes (kind_of) and the renderer draws
whatever patches come out, so a new light type is one more entry here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

SPOT_VALUES = 10
CELLS = 8              # a rect's cells along each side; a disk's as many cells, a cylinder's pieces this many


@dataclass(frozen=True)
class LocalLight:
    kind: str                     # one of KINDS
    path: str
    to_world: np.ndarray          # 4x4, column convention
    radiance: np.ndarray          # rgb L (UsdLux emission), before normalize
    normalize: bool
    width: float = 1.0            # rect
    height: float = 1.0           # rect
    radius: float = 0.5           # sphere, disk, cylinder
    length: float = 1.0           # cylinder
    triangles: np.ndarray | None = None    # mesh: (n, 3, 3) world vertices, front by the right-hand rule
    normals: np.ndarray | None = None      # mesh: (n, 3) world unit normal of each triangle's front
    double_sided: bool = False             # mesh: both sides emit


def read(prim, time, xf_cache, emission, matrix) -> LocalLight:
    """The light of a prim some kind takes (kind_of) at time: its sizes checked
    (finite and positive, else an InputError naming them), its transform, its
    emission."""
    from pxr import UsdLux

    from sylva.errors import InputError

    kind = kind_of(prim)
    sizes = {}
    for name in kind.sizes:
        attr = prim.GetAttribute(f"inputs:{name}")
        value = attr.Get(time) if attr else None
        value = getattr(LocalLight, name) if value is None else float(value)
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{prim.GetPath()}.inputs:{name}: {value} must be a finite size above 0")
        sizes[name] = value
    normalize = bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(time))
    m = matrix(xf_cache.GetLocalToWorldTransform(prim))
    if not (np.all(np.isfinite(m)) and abs(np.linalg.det(m[:3, :3])) > 1e-18):
        raise InputError(f"{prim.GetPath()}: its transform is singular or non-finite")
    light = LocalLight(kind=kind.name, path=str(prim.GetPath()), to_world=m,
                       radiance=np.asarray(emission(UsdLux.LightAPI(prim), time), np.float64), normalize=normalize,
                       **sizes)
    return kind.read(prim, time, light) if kind.read is not None else light


def _world(m, p):
    return (m[:3, :3] @ np.asarray(p, np.float64).T).T + m[:3, 3]


def _cells(light: LocalLight):
    """(centres (n, 3), areas (n,), emitting axis (n, 3)) of a rect's or disk's cells in world space."""
    m = light.to_world
    if light.kind == "RectLight":
        n = CELLS
        u = (np.arange(n) + 0.5) / n - 0.5
        x, y = np.meshgrid(u * light.width, u * light.height, indexing="ij")
        centre = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
        du, dv = np.array([light.width / n, 0, 0]), np.array([0, light.height / n, 0])
        areas = np.full(n * n, np.linalg.norm(np.cross(m[:3, :3] @ du, m[:3, :3] @ dv)))
    else:   # disk: rings of equal area, each cut into cells of about square shape
        rings = max(1, int(round(math.sqrt(CELLS * CELLS / math.pi))))
        pts, parts = [], []
        total = CELLS * CELLS
        edges = light.radius * np.sqrt(np.arange(rings + 1) / rings)
        for k in range(rings):
            count = max(1, int(round(total / rings)))
            r_mid = math.sqrt(0.5 * (edges[k] ** 2 + edges[k + 1] ** 2))
            a = (np.arange(count) + 0.5) * 2 * math.pi / count
            pts.append(np.stack([r_mid * np.cos(a), r_mid * np.sin(a), np.zeros(count)], 1))
            parts.append(np.full(count, math.pi * (edges[k + 1] ** 2 - edges[k] ** 2) / count))
        centre = np.concatenate(pts)
        # a linear map scales plane areas by |det| of its restriction to the plane: |M x . M y| cross
        stretch = np.linalg.norm(np.cross(m[:3, :3] @ np.array([1.0, 0, 0]), m[:3, :3] @ np.array([0, 1.0, 0])))
        areas = np.concatenate(parts) * stretch
    axis = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
    # the emitting side's normal: -Z carried by the inverse transpose (normals under non-uniform scale)
    normal = np.linalg.inv(m[:3, :3]).T @ np.array([0.0, 0.0, -1.0])
    normal = normal / np.linalg.norm(normal) * (1.0 if normal @ axis >= 0 else -1.0)
    return _world(m, centre), areas, np.broadcast_to(normal, (len(areas), 3))


def area(light: LocalLight) -> float:
    """The light's world emitting surface area (inputs:normalize divides by it)."""
    return float(KINDS[light.kind].area(light))


def _side_scale(m) -> float:
    """A cylinder's radius scale: the geometric mean of its transform's Y and Z stretch."""
    return math.sqrt(np.linalg.norm(m[:3, :3] @ np.array([0, 1.0, 0])) * np.linalg.norm(m[:3, :3] @ np.array([0, 0, 1.0])))


def _mean_scale(m) -> float:
    return float(abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0))


def patches(lights) -> np.ndarray:
    """(n, SPOT_VALUES) float64 of every light's patches (none: shape (0, SPOT_VALUES))."""
    rows = []
    for light in lights:
        L = np.asarray(light.radiance, np.float64)
        if light.normalize:
            a = area(light)
            if a <= 0:
                continue            # no surface (a mesh light without faces): nothing to emit
            L = L / a
        rows.append(np.asarray(KINDS[light.kind].patches(light, L), np.float64).reshape(-1, SPOT_VALUES))
    if not rows:
        return np.zeros((0, SPOT_VALUES), np.float64)
    return np.ascontiguousarray(np.concatenate(rows), np.float64)


# ---------------------------------------------------------------- the kinds

def _sphere_area(light):
    return 4 * math.pi * (light.radius * _mean_scale(light.to_world)) ** 2


def _sphere_patches(light, L):
    m = light.to_world
    r = light.radius * _mean_scale(m)
    return np.concatenate([m[:3, 3], np.zeros(3), [0.0], L * math.pi * r * r])[None]


def _plane_area(light):
    return _cells(light)[1].sum()


def _plane_patches(light, L):
    centre, areas, normal = _cells(light)
    return np.concatenate([centre, normal, np.ones((len(areas), 1)), areas[:, None] * L[None]], 1)


def _cylinder_area(light):
    ax = np.linalg.norm(light.to_world[:3, :3] @ np.array([1.0, 0, 0]))
    return 2 * math.pi * light.radius * _side_scale(light.to_world) * light.length * ax


def _cylinder_patches(light, L):
    m, n = light.to_world, CELLS
    x = ((np.arange(n) + 0.5) / n - 0.5) * light.length
    centre = _world(m, np.stack([x, np.zeros(n), np.zeros(n)], 1))
    axis = m[:3, :3] @ np.array([1.0, 0, 0])
    piece = np.linalg.norm(axis) * light.length / n
    axis = axis / np.linalg.norm(axis)
    intensity = L * 2 * light.radius * _side_scale(m) * piece
    return np.concatenate([centre, np.broadcast_to(axis, (n, 3)), np.full((n, 1), 2.0),
                           np.broadcast_to(intensity, (n, 3))], 1)


@dataclass(frozen=True)
class Kind:
    """A light type: `takes(prim)`, the size inputs it reads (inputs:<name>,
    LocalLight's defaults where unauthored), `read(prim, time, light)` for
    more than sizes (None: nothing more), its world area and its patches
    (light, L after normalize) -> (n, SPOT_VALUES)."""
    name: str
    takes: Callable
    sizes: tuple
    area: Callable
    patches: Callable
    read: Callable | None = None


def _read_mesh(prim, time, light):
    """A mesh light's triangles in world space and each one's front normal."""
    from dataclasses import replace

    from pxr import UsdGeom

    from sylva.errors import InputError

    mesh = UsdGeom.Mesh(prim)
    points = mesh.GetPointsAttr().Get(time)
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    if not points or not counts or not indices:       # emits nothing (notes() says so)
        return replace(light, triangles=np.zeros((0, 3, 3)), normals=np.zeros((0, 3)))
    pts, idx, counts = np.asarray(points, np.float64), np.asarray(indices, np.int64), np.asarray(counts, np.int64)
    if idx.max() >= len(pts) or idx.min() < 0 or counts.sum() != len(idx) or counts.min() < 3:
        raise InputError(f"{prim.GetPath()}.faceVertexIndices: indices do not match points/counts")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{prim.GetPath()}.points: not finite (NaN or inf) at time {time}")
    tris = []
    start = 0
    for c in counts:                       # a fan of each face
        face = idx[start:start + c]
        start += c
        for k in range(1, c - 1):
            tris.append((face[0], face[k], face[k + 1]))
    local = pts[np.asarray(tris, np.int64)]                          # (n, 3, 3)
    normal = np.cross(local[:, 1] - local[:, 0], local[:, 2] - local[:, 0])
    if mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
        normal = -normal
    m = light.to_world
    normal = normal @ np.linalg.inv(m[:3, :3])            # n_world = M^-T n (rows)
    length = np.linalg.norm(normal, axis=1)
    keep = length > 0                                      # degenerate faces emit nothing
    world = local[keep] @ m[:3, :3].T + m[:3, 3]
    return replace(light, triangles=world, normals=normal[keep] / length[keep, None],
                   double_sided=bool(mesh.GetDoubleSidedAttr().Get(time)))


def _mesh_area(light):
    t = light.triangles
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()


def _mesh_patches(light, L):
    t = light.triangles
    if not len(t):
        return np.zeros((0, SPOT_VALUES))
    s = max(1, math.ceil(math.sqrt(CELLS * CELLS / max(1, len(t)))))
    # the sub-triangles' centroids in barycentric (b, c) of each triangle: s^2 of equal area
    bc = [((i + 1 / 3) / s, (j + 1 / 3) / s) for i in range(s) for j in range(s - i)] + \
         [((i + 2 / 3) / s, (j + 2 / 3) / s) for i in range(s) for j in range(s - i - 1)]
    bc = np.asarray(bc, np.float64)                                  # (s^2, 2)
    a, e1, e2 = t[:, 0], t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    centre = (a[:, None] + bc[None, :, :1] * e1[:, None] + bc[None, :, 1:] * e2[:, None]).reshape(-1, 3)
    sub = (0.5 * np.linalg.norm(np.cross(e1, e2), axis=1) / (s * s)).repeat(len(bc))
    normal = light.normals.repeat(len(bc), axis=0)
    sides = [normal, -normal] if light.double_sided else [normal]
    return np.concatenate([np.concatenate([centre, n, np.ones((len(sub), 1)), sub[:, None] * L[None]], 1)
                           for n in sides])


def _mesh_light(prim) -> bool:
    from pxr import UsdGeom, UsdLux

    return prim.IsA(UsdGeom.Mesh) and prim.HasAPI(UsdLux.MeshLightAPI)


def _typed(name):
    return lambda prim: prim.GetTypeName() == name


KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("SphereLight", _typed("SphereLight"), ("radius",), _sphere_area, _sphere_patches),
    Kind("RectLight", _typed("RectLight"), ("width", "height"), _plane_area, _plane_patches),
    Kind("DiskLight", _typed("DiskLight"), ("radius",), _plane_area, _plane_patches),
    Kind("CylinderLight", _typed("CylinderLight"), ("length", "radius"), _cylinder_area, _cylinder_patches),
    Kind("MeshLight", _mesh_light, (), _mesh_area, _mesh_patches, _read_mesh),
)}


def kind_of(prim) -> Kind | None:
    """The kind that takes this light prim, or None (Sylva does not render it)."""
    for kind in KINDS.values():
        if kind.takes(prim):
            return kind
    return None


def names() -> str:
    """The local light types rendered, for a note: "Sphere, Rect, Disk and Cylinder lights"."""
    short = [n[:-5] if n.endswith("Light") else n for n in KINDS]
    return f"{', '.join(short[:-1])} and {short[-1]} lights" if len(short) > 1 else f"{short[0]} lights"


def notes(prim, time) -> list[str]:
    """A note for each thing of a local light Sylva does not render."""
    said = [f"{prim.GetPath()}.{what} is not rendered: the light is rendered without it"
            for what in unsupported(prim, time)]
    if _mesh_light(prim):
        from pxr import UsdGeom

        mesh = UsdGeom.Mesh(prim)
        if not (mesh.GetPointsAttr().Get(time) and mesh.GetFaceVertexCountsAttr().Get(time)):
            said.append(f"mesh light {prim.GetPath()} has no faces: it emits nothing")
    return said


def unsupported(prim, time) -> list[str]:
    """What of a local light Sylva does not render (a note each): shaping, a rect's texture, filters."""
    said = []
    for attr in prim.GetAttributes():
        name = attr.GetName()
        if name.startswith("inputs:shaping:") and attr.HasAuthoredValue():
            said.append(name)
    if prim.GetTypeName() == "RectLight":
        tex = prim.GetAttribute("inputs:texture:file")
        if tex and tex.HasAuthoredValue() and tex.Get(time):
            said.append("inputs:texture:file")
    if _mesh_light(prim):
        from pxr import UsdShade

        sync = prim.GetAttribute("light:materialSyncMode")
        mode = sync.Get(time) if sync else None
        if (mode or "materialGlowTintsLight") != "noMaterialResponse" and \
                UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]:
            said.append(f"light:materialSyncMode ({mode or 'materialGlowTintsLight'}: the bound material's glow)")
    rel = prim.GetRelationship("light:filters")
    if rel and rel.GetTargets():
        said.append("light:filters")
    return said


# ---------------------------------------------------------------- the impostors' approximation

IMPOSTOR_VALUES = SPOT_VALUES + 1      # a patch's values, then the least squared distance it is read at


@dataclass(frozen=True)
class ImpostorLights:
    """The local lights as the impostor kernels take them (camera.Lights' local_*
    fields). The bakes hold the key sun's and the dome's light, not these, so:

    - surfaces: every patch as the reference's (kernels/volume.spot_light), not
      shadowed by the trees (their shadow cards face the sun), only by meshes;
    - a tree's texel at world point p: its baked dome share (the colour the dome
      alone lights, with the tree's own occlusion of it) times E(p) / (2 pi
      L_up), E(p) = sum I(w_out) / d^2 over the lights' lumps (one a light, or
      one an emitting side), L_up the dome's mean radiance over the upper
      hemisphere the bake's ground leaves it. Exact for an optically thin,
      isotropic tree (each voxel sees the dome's upper half of radiance L_up,
      in-scattering L_up / 2 per unit albedo, and the light E / (4 pi)), an
      ambient estimate otherwise: it leaves out which side of a dense tree
      faces the light, the phase's asymmetry and the other trees' shadows;
    - without dome light, from the sun's part instead (the colour less its dome
      share) times E(p) / E_sun: the light's self-shadow taken as the sun's;
    - without either (nothing baked to scale), base 0: the surfaces only, a note.

    ground (n, IMPOSTOR_VALUES), trees (m, IMPOSTOR_VALUES), scale (3,) rgb,
    base 0 (none) | 1 (dome share) | 2 (sun part)."""
    ground: np.ndarray
    trees: np.ndarray
    scale: np.ndarray
    base: int

    @staticmethod
    def none() -> "ImpostorLights":
        empty = np.zeros((0, IMPOSTOR_VALUES), np.float64)
        return ImpostorLights(empty, empty, np.zeros(3), 0)


def _lumps(light: LocalLight, rows: np.ndarray) -> np.ndarray:
    """One patch per emitting side of a light (rows: its patches after
    normalize): at the intensity-weighted centroid, the side's total intensity,
    read no closer than the side's extent (a sphere's radius): the far field of
    the light, which a texel's light needs, not its near field."""
    out = []
    key = np.round(rows[:, 3:7], 6)
    for side in np.unique(key, axis=0):
        part = rows[np.all(key == side, axis=1)]
        w = part[:, 7:10].sum(1)
        if not np.any(w > 0):
            continue
        centre = (part[:, :3] * w[:, None]).sum(0) / w.sum()
        reach = float(np.sqrt(((part[:, :3] - centre) ** 2).sum(1).max()))
        if light.kind == "SphereLight":
            reach = max(reach, light.radius * _mean_scale(light.to_world))
        out.append(np.concatenate([centre, part[0, 3:7], part[:, 7:10].sum(0), [reach * reach]]))
    return np.asarray(out, np.float64).reshape(-1, IMPOSTOR_VALUES)


def for_impostors(scene) -> ImpostorLights:
    """The scene's local lights as the impostor kernels approximate them (ImpostorLights)."""
    if not scene.local_lights:
        return ImpostorLights.none()
    ground, trees = [], []
    for light in scene.local_lights:
        rows = patches((light,))
        if not len(rows):
            continue
        ground.append(np.concatenate([rows, np.zeros((len(rows), 1))], 1))
        trees.append(_lumps(light, rows))
    if not ground:
        return ImpostorLights.none()
    ground, trees = np.concatenate(ground), np.concatenate(trees)
    base, scale = 0, np.zeros(3)
    l_up = dome_upper_radiance(scene)
    e_sun = np.asarray(scene.sun.irradiance, np.float64)
    if np.all(l_up > 0):
        base, scale = 1, 1.0 / (2 * math.pi * l_up)
    elif np.all(e_sun > 0):
        base, scale = 2, 1.0 / e_sun
    return ImpostorLights(np.ascontiguousarray(ground), np.ascontiguousarray(trees), scale, base)


def dome_upper_radiance(scene) -> np.ndarray:
    """The dome's mean radiance (rgb) over the hemisphere above the trees (their
    prototypes' +Z in world, the bakes' up; the world's Z without trees), as the
    bakes' ground leaves it to them."""
    sky = np.asarray(scene.sky, np.float64)
    if scene.dome is None:
        return sky
    from sylva.kernels.dome import directions

    up = np.array([0.0, 0.0, 1.0])
    if len(scene.instances):
        z = np.asarray(scene.instances.to_world, np.float64)[:, :3, 2].sum(0)
        if np.linalg.norm(z) > 0:
            up = z / np.linalg.norm(z)
    img = np.asarray(scene.dome.texture, np.float64)
    d, sa = directions(*img.shape[:2])
    world = d @ np.asarray(scene.dome.frame, np.float64)       # map frame -> world (frame: world -> map)
    above = (world @ up) > 0
    w = sa * above
    return (img * w[..., None]).sum((0, 1)) / max(w.sum(), 1e-30)
