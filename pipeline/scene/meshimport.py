"""`sylva import-mesh`: a tree mesh voxelised into a Sylva tree asset.

    sylva import-mesh MESH -o ASSET_DIR [--voxel SIZE] [--leaf-density D] [--wood-density D]
                           [--texture IMAGE] [--name NAME]

MESH is OBJ, PLY, STL, VTK/VTP (read by pyvista) or a USD file (every
UsdGeomMesh, in world space, but guides and proxies). Each connected part of
the mesh is either closed (every edge shared by two triangles: a trunk or a
branch) or open (leaf cards):

- a closed part fills the voxels inside it: density = wood density times the
  fraction of the voxel inside (4 x 4 x 4 samples a voxel, pyvista's
  enclosed-points test);
- an open part covers the voxels it passes through: density = leaf density
  times the card area inside the voxel over the voxel's face area h^2 (the
  cards are sampled by area, about 16 samples per h^2, each sample weighted by
  the opacity texture's alpha at its UV when --texture is given). A card
  through a voxel parallel to a face has coverage 1; the sum of coverage * h^2
  is the cards' (opaque) area.

Colour: the mesh's vertex colours (PLY/VTK RGB(A), USD displayColor, constant,
uniform or vertex), else --texture's RGB at the UVs, else bark and leaf
defaults; averaged per voxel by each sample's density. Values sit on the grid
points (a voxel is the cell of side h around a point), as Sylva's fields do;
the grid starts so that the mesh's bounding box begins on a voxel face.
Memory: the grid holds 16 bytes a point (density and colour, float32) plus the
per-part sample buffers; the grid's size is checked against the memory
available before it is allocated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import files

BARK = (0.30, 0.22, 0.14)
LEAF = (0.20, 0.38, 0.10)
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".vtk", ".vtp")
USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


@dataclass
class Triangles:
    """A triangle soup: corners (m, 3, 3), colours per corner (m, 3, 3) or
    None, texture coordinates per corner (m, 3, 2) or None."""

    corners: np.ndarray
    colors: np.ndarray | None = None
    uvs: np.ndarray | None = None


def _from_pyvista(mesh, where: str) -> Triangles:
    import pyvista as pv

    if isinstance(mesh, pv.MultiBlock):
        mesh = mesh.combine()
    if not isinstance(mesh, pv.PolyData):
        mesh = mesh.extract_surface(algorithm="dataset_surface")
    mesh = mesh.triangulate()
    if mesh.n_cells == 0:
        raise InputError(f"{where}: no faces")
    faces = np.asarray(mesh.faces).reshape(-1, 4)[:, 1:]
    pts = np.asarray(mesh.points, np.float64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(pts)):
        raise InputError(f"{where}: a face refers to vertex {int(faces.max()) + 1 if faces.max() >= len(pts) else int(faces.min())}"
                         f" of {len(pts)}")
    colors = None
    for name in ("RGB", "RGBA", "Colors", "colors", "rgb", "rgba"):
        if name in mesh.point_data:
            c = np.asarray(mesh.point_data[name], np.float64)[:, :3]
            colors = (c / 255.0 if c.max() > 1.0 else c)[faces]
            break
    uvs = None
    tc = mesh.active_texture_coordinates
    if tc is not None and len(tc) == len(pts):
        uvs = np.asarray(tc, np.float64)[faces]
    return Triangles(pts[faces], colors, uvs)


def _from_usd(path: Path) -> Triangles:
    from pxr import Usd, UsdGeom

    from sylva.scene import scene_index

    stage = scene_index.open_stage(path)
    parts = []
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        if UsdGeom.Imageable(prim).ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = np.asarray(mesh.GetPointsAttr().Get() or [], np.float64)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
        idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
        if not len(pts) or not len(counts):
            continue
        if idx.max() >= len(pts) or counts.sum() != len(idx):
            raise InputError(f"{prim.GetPath()}.faceVertexIndices: indices do not match points/counts")
        m = np.array(xf.GetLocalToWorldTransform(prim), np.float64)          # row vectors
        world = pts @ m[:3, :3] + m[3, :3]
        tris, face_of, corner = [], [], []
        start = 0
        for f, c in enumerate(counts):
            for k in range(1, c - 1):
                tris.append((idx[start], idx[start + k], idx[start + k + 1]))
                corner.append((start, start + k, start + k + 1))
                face_of.append(f)
            start += c
        tris, face_of, corner = np.asarray(tris), np.asarray(face_of), np.asarray(corner)
        colors = None
        pv_ = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if pv_ and pv_.HasValue():
            vals = np.asarray(pv_.ComputeFlattened(), np.float64).reshape(-1, 3)
            interp = pv_.GetInterpolation()
            if interp == UsdGeom.Tokens.constant or len(vals) == 1:
                colors = np.broadcast_to(vals[0], (len(tris), 3, 3)).copy()
            elif interp == UsdGeom.Tokens.uniform and len(vals) == len(counts):
                colors = np.repeat(vals[face_of][:, None, :], 3, axis=1)
            elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(vals) == len(pts):
                colors = vals[tris]
            elif interp == UsdGeom.Tokens.faceVarying and len(vals) == len(idx):
                colors = vals[corner]
        parts.append(Triangles(world[tris], colors, None))
    if not parts:
        raise InputError(f"{path}: no UsdGeomMesh with faces")
    if any(p.colors is None for p in parts) and any(p.colors is not None for p in parts):
        for p in parts:
            if p.colors is None:
                p.colors = np.full(p.corners.shape, np.nan)
    colors = np.concatenate([p.colors for p in parts]) if parts[0].colors is not None else None
    return Triangles(np.concatenate([p.corners for p in parts]), colors, None)


def _read_pyvista(path: Path) -> Triangles:
    """A mesh file through pyvista (VTK's readers), in this process."""
    import pyvista as pv

    try:
        mesh = pv.read(str(path))
    except Exception as exc:
        raise InputError(f"{path}: cannot read the mesh: {str(exc).splitlines()[0][:160]}") from None
    return _from_pyvista(mesh, str(path))


_CHILD = """
import sys
import numpy as np
import sylva
from sylva.errors import InputError
from sylva.scene import meshimport
try:
    t = meshimport._read_pyvista(meshimport.Path(sys.argv[1]))
except InputError as exc:
    print(exc, file=sys.stderr)
    sys.exit(2)
arrays = {"corners": t.corners}
if t.colors is not None:
    arrays["colors"] = t.colors
if t.uvs is not None:
    arrays["uvs"] = t.uvs
np.savez(sys.argv[2], **arrays)
"""


def _read_isolated(path: Path) -> Triangles:
    """A mesh file read in a child process: VTK's readers crash on some
    malformed files (a garbage .ply took the process down with SIGSEGV), and
    a farm takes a crash for a machine fault; here it is an InputError naming
    the file."""
    import signal
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="sylva-mesh-") as tmp:
        out = Path(tmp) / "mesh.npz"
        try:
            proc = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(out)], capture_output=True,
                                  text=True, timeout=900)
        except subprocess.TimeoutExpired:
            raise InputError(f"{path}: cannot read the mesh: its reader took more than 900 s") from None
        if proc.returncode < 0:
            name = signal.Signals(-proc.returncode).name if -proc.returncode in signal.valid_signals() else "a signal"
            raise InputError(f"{path}: cannot read the mesh: the reader crashed on it ({name}); is it a valid "
                             f"{path.suffix.lstrip('.').upper()} file?")
        lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
        if proc.returncode == 2 and lines:
            raise InputError(lines[-1])
        if proc.returncode or not out.exists():
            raise InputError(f"{path}: cannot read the mesh: {(lines[-1] if lines else 'its reader failed')[:160]}")
        with np.load(out) as data:
            return Triangles(data["corners"], data["colors"] if "colors" in data else None,
                             data["uvs"] if "uvs" in data else None)


def read_mesh(path) -> Triangles:
    """The triangles of a mesh file; an InputError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file does not exist")
    suffix = path.suffix.lower()
    if suffix in USD_SUFFIXES:
        tris = _from_usd(path)
    elif suffix in MESH_SUFFIXES:
        tris = _read_isolated(path)
    else:
        raise InputError(f"{path}: unknown mesh format; use {', '.join(MESH_SUFFIXES + USD_SUFFIXES)}")
    if not np.all(np.isfinite(tris.corners)):
        raise InputError(f"{path}: non-finite vertex positions")
    return tris


def parts(tris: Triangles) -> list[tuple[np.ndarray, bool]]:
    """(triangle indices, closed) per connected part: triangles are joined by
    shared vertex positions; a part is closed when each of its edges is shared
    by exactly two of its triangles."""
    corners = tris.corners.reshape(-1, 3)
    _, vid = np.unique(np.round(corners, 9), axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    n = int(vid.max()) + 1
    parent = np.arange(n)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b, c in vid:
        ra, rb, rc = find(a), find(b), find(c)
        parent[rb] = ra
        parent[find(rc)] = ra
    roots = np.array([find(v) for v in vid[:, 0]])
    out = []
    for r in np.unique(roots):
        sel = np.nonzero(roots == r)[0]
        e = np.sort(np.concatenate([vid[sel][:, [0, 1]], vid[sel][:, [1, 2]], vid[sel][:, [2, 0]]]), axis=1)
        _, counts = np.unique(e, axis=0, return_counts=True)
        out.append((sel, bool(np.all(counts == 2))))
    return out


def _texture(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"--texture {path}: cannot read image: {oiio.geterror()}")
    try:
        px = np.asarray(inp.read_image(format=oiio.FLOAT), np.float32)
    finally:
        inp.close()
    if px.ndim == 2:
        px = px[..., None]
    rgb = px[..., :3] if px.shape[2] >= 3 else np.repeat(px[..., :1], 3, axis=2)
    alpha = px[..., 3] if px.shape[2] >= 4 else (px[..., 1] if px.shape[2] == 2 else np.ones(px.shape[:2]))
    return rgb, alpha


def _lookup(img, uv):
    """Nearest texel of an (h, w, ...) image at UVs (v up, as OBJ and USD have them)."""
    h, w = img.shape[:2]
    x = np.clip((uv[:, 0] % 1.0) * w, 0, w - 1).astype(int)
    y = np.clip((1.0 - uv[:, 1] % 1.0) * h, 0, h - 1).astype(int)
    return img[y, x]


def _area_samples(corners: np.ndarray, h: float, per_face_area: float = 16.0):
    """Points on the triangles, about per_face_area samples per h^2 (at least
    one a triangle), as (triangle index, barycentric (k, 3), weight = area per
    sample): stratified on a triangular lattice, so each triangle's samples
    cover it evenly and their weights sum to its area."""
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    tri_ids, bary, weight = [], [], []
    for t in np.nonzero(area > 0)[0]:
        m = max(1, int(math.ceil(math.sqrt(area[t] / (h * h) * per_face_area * 2.0))))   # lattice rows
        # the m^2 sub-triangles of a subdivision into m rows: their centroids
        pts = []
        for i in range(m):
            for j in range(m - i):
                pts.append(((i + 1 / 3) / m, (j + 1 / 3) / m))            # upward sub-triangle
                if j < m - i - 1:
                    pts.append(((i + 2 / 3) / m, (j + 2 / 3) / m))        # downward one
        uv = np.asarray(pts)
        b = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        tri_ids.append(np.full(len(b), t))
        bary.append(b)
        weight.append(np.full(len(b), area[t] / len(b)))
    if not tri_ids:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(tri_ids), np.concatenate(bary), np.concatenate(weight)


def voxelise(tris: Triangles, voxel: float | None = None, *, leaf_density: float = 1.0, wood_density: float = 3.0,
             texture=None, max_points: int = 256) -> tuple[dict, tuple, tuple, dict]:
    """(grids {'density', 'color'}, origin, spacing, stats) of a triangle soup."""
    lo, hi = tris.corners.reshape(-1, 3).min(0), tris.corners.reshape(-1, 3).max(0)
    extent = float(np.max(hi - lo))
    if not extent > 0:
        raise InputError("the mesh has no extent")
    h = float(voxel) if voxel else extent / 63.0
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        cells = (hi - lo) / h
    if not (np.all(np.isfinite(cells)) and np.all(cells <= max_points)):
        raise InputError(f"--voxel {h:g}: more than {max_points} grid points an axis; at most {max_points} points "
                         "an axis (use a larger --voxel)")
    dims = np.ceil(cells - 1e-9).astype(int) + 3             # a point of margin on each side
    if np.any(dims > max_points):
        raise InputError(f"--voxel {h:g}: a {dims[0]} x {dims[1]} x {dims[2]} grid; at most {max_points} points "
                         f"an axis (use a larger --voxel)")
    files.check_memory(float(np.prod(dims)) * 64, f"--voxel {h:g}: a {dims[0]} x {dims[1]} x {dims[2]} grid")
    origin = lo - 1.5 * h          # the mesh's bounding box starts on a voxel's face, a voxel in
    density = np.zeros(dims, np.float64)
    color_sum = np.zeros(tuple(dims) + (3,), np.float64)
    stats = {"closed_parts": 0, "open_parts": 0, "card_area": 0.0, "wood_volume": 0.0}
    tex_rgb = tex_alpha = None
    if texture is not None:
        tex_rgb, tex_alpha = _texture(texture)
    for sel, closed in parts(tris):
        corners = tris.corners[sel]
        if closed:
            stats["closed_parts"] += 1
            frac, col = _fill(corners, tris.colors[sel] if tris.colors is not None else None, origin, h, dims)
            density += wood_density * frac
            color_sum += wood_density * frac[..., None] * col
            stats["wood_volume"] += float(frac.sum() * h ** 3)
            continue
        stats["open_parts"] += 1
        ids, bary, w = _area_samples(corners, h)
        pos = np.einsum("kc,kcd->kd", bary, corners[ids])
        col = np.einsum("kc,kcd->kd", bary, tris.colors[sel][ids]) if tris.colors is not None else None
        if tex_alpha is not None and tris.uvs is not None:
            uv = np.einsum("kc,kcd->kd", bary, tris.uvs[sel][ids])
            w = w * _lookup(tex_alpha, uv)
            if col is None:
                col = _lookup(tex_rgb, uv)
        if col is None:
            col = np.broadcast_to(np.asarray(LEAF), (len(ids), 3))
        ijk = np.rint((pos - origin) / h).astype(int)
        cover = w / (h * h)
        np.add.at(density, tuple(ijk.T), leaf_density * cover)
        np.add.at(color_sum, tuple(ijk.T), (leaf_density * cover)[:, None] * np.nan_to_num(col, nan=0.5))
        stats["card_area"] += float(w.sum())
    filled = density > 0
    color = np.empty_like(color_sum)
    mean = color_sum[filled].sum(0) / max(density[filled].sum(), 1e-30) if filled.any() else np.asarray(LEAF)
    color[:] = mean
    color[filled] = color_sum[filled] / density[filled][:, None]
    grids = {"density": density.astype(np.float32), "color": np.clip(color, 0.0, 1.0).astype(np.float32)}
    return grids, tuple(map(float, origin)), (h, h, h), stats


def _fill(corners, colors, origin, h, dims, sub: int = 4):
    """Fraction of each voxel (cell of side h around a grid point) inside a
    closed part, by sub^3 samples a voxel; colour of the nearest vertex."""
    import pyvista as pv

    flat = corners.reshape(-1, 3)
    faces = np.hstack([np.full((len(corners), 1), 3), np.arange(len(flat)).reshape(-1, 3)]).ravel()
    surface = pv.PolyData(flat, faces).clean()
    lo_i = np.maximum(np.floor((flat.min(0) - origin) / h).astype(int) - 1, 0)
    hi_i = np.minimum(np.ceil((flat.max(0) - origin) / h).astype(int) + 1, np.asarray(dims) - 1)
    ax = [np.arange(a, b + 1) for a, b in zip(lo_i, hi_i)]
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    gi, gj, gk = np.meshgrid(*ax, indexing="ij")
    centres = np.stack([gi, gj, gk], -1).reshape(-1, 3) * h + origin
    o = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), -1).reshape(-1, 3) * h
    samples = (centres[:, None, :] + o[None]).reshape(-1, 3)
    inside = pv.PolyData(samples).select_interior_points(surface, check_surface=False)["selected_points"]
    frac_box = np.asarray(inside, np.float64).reshape(len(centres), -1).mean(1)
    frac = np.zeros(dims, np.float64)
    frac[gi.ravel(), gj.ravel(), gk.ravel()] = frac_box
    col = np.broadcast_to(np.asarray(BARK, np.float64), tuple(dims) + (3,)).copy()
    if colors is not None and np.all(np.isfinite(colors)):
        near = np.empty(len(centres), int)
        step = max(1, int(2e7 // max(len(flat), 1)))
        for s in range(0, len(centres), step):        # the nearest corner's colour, in blocks
            near[s:s + step] = np.argmin(((centres[s:s + step, None, :] - flat[None]) ** 2).sum(-1), axis=1)
        col[gi.ravel(), gj.ravel(), gk.ravel()] = colors.reshape(-1, 3)[near]
    return frac, col


def import_mesh(mesh_path, out_dir, *, voxel=None, leaf_density=1.0, wood_density=3.0, texture=None, name=None,
                gamma: float = 4.0, say=print) -> Path:
    """Voxelise a mesh file into the tree asset <out_dir>/<name>/<name>.usda; returns its path."""
    from sylva.scene import authoring
    from sylva.tools import checks

    mesh_path = Path(mesh_path)
    name = files.check_name(name or mesh_path.stem, "--name")
    if voxel is not None:
        checks.positive(voxel, "--voxel", "world units")
    checks.positive(leaf_density, "--leaf-density")
    checks.positive(wood_density, "--wood-density")
    checks.folder(out_dir, "-o")
    if texture is not None and not Path(texture).is_file():
        raise InputError(f"--texture {texture}: image does not exist")
    tris = read_mesh(mesh_path)
    grids, origin, spacing, stats = voxelise(tris, voxel, leaf_density=leaf_density, wood_density=wood_density,
                                             texture=texture)
    path = authoring.write_volume_asset(Path(out_dir), name, grids, origin, spacing, gamma,
                                        {"sylva:source": str(mesh_path.name)})
    d = grids["density"].shape
    say(f"{mesh_path.name}: {stats['closed_parts']} closed part(s) ({stats['wood_volume']:.3g} volume), "
        f"{stats['open_parts']} open part(s) ({stats['card_area']:.3g} card area), grid {d[0]} x {d[1]} x {d[2]} "
        f"at {spacing[0]:.4g} -> {path}")
    return path
