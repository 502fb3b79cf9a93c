"""OpenVDB fields: one grid of a .vdb file read as a dense Field, dense grids written as .vdb.

A studio's volumes are OpenVDB files named by `OpenVDBAsset` prims
(`filePath`, `fieldName`, `fieldIndex`). Sylva's kernels want dense grids, so
a sparse grid becomes dense over the bounding box of its active voxels, grown
by one voxel of background each way (trilinear sampling falls to the
background across that voxel, as OpenVDB's own sampler does at the edge of
the active region). Memory is therefore the box's voxel count times 4 bytes
(float) or 12 bytes (vec3), not the active voxel count: a hollow or scattered
grid costs its whole box (checked against the memory available before it is
allocated).

Values are read and written by xuvdb (`read_vdb`, `write_vdb`, pure Python on
numpy, no OpenVDB installation): float, double, half and vec3s trees;
uncompressed, zip, active-mask and (with the `blosc` package) Blosc value
blocks; active tiles are materialised. The file's grid list and each grid's
transform are read here, from the header and descriptors, without touching a
voxel. OpenVDB applies an AffineMap's matrix to row vectors, world =
[i j k 1] * M with the translation in the fourth row (openvdb/math/Maps.h,
AffineMap::applyMap); xuvdb reads and writes that matrix transposed, so its
rotations and offsets are not used. Grids are written axis-aligned
(ScaleTranslateMap), on which OpenVDB, xuvdb and tinyvdb agree. (tinyvdb 0.9,
the C++ reader, is the tests' second implementation: it cannot create a file,
reads no voxel of a vec3s grid and no Blosc block here.)

Values sit at integer indices (voxel centres), index -> world as the map says,
the same convention as Sylva's points (origin + i * spacing). A rotated grid
keeps its rotation as the Field's `frame` (grid frame -> the Volume's local
space), which the scene index folds into every instance's transform.

The method in the project's words: docs/method.md, section 8.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import struct
import uuid
import warnings
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import files

SCALAR_TYPES = {"Tree_float_5_4_3": 1, "Tree_double_5_4_3": 1, "Tree_float_5_4_3_HalfFloat": 1,
                "Tree_vec3s_5_4_3": 3, "Tree_vec3s_5_4_3_HalfFloat": 3}
MAGIC = 0x56444220


def _libraries():
    # xuvdb imports its kernel runtime (quadrants), which announces itself on stdout and stderr
    os.environ.setdefault("ENABLE_QUADRANTS_HEADER_PRINT", "0")
    os.environ.setdefault("QD_LOG_LEVEL", "error")
    import xuvdb
    return xuvdb


class _Reader:
    """Little-endian reads from an open file, each checked against its end."""

    def __init__(self, fh, path):
        self.fh, self.path = fh, path

    def take(self, n: int) -> bytes:
        b = self.fh.read(n)
        if len(b) != n:
            raise InputError(f"{self.path}: truncated OpenVDB file")
        return b

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def i64(self) -> int:
        return struct.unpack("<q", self.take(8))[0]

    def string(self) -> str:
        n = self.u32()
        if n > 1 << 20:
            raise InputError(f"{self.path}: corrupt OpenVDB file (a {n}-byte name)")
        return self.take(n).decode("utf-8", "replace")

    def skip_metadata(self) -> None:
        for _ in range(self.u32()):
            self.string(), self.string()
            self.fh.seek(self.u32(), os.SEEK_CUR)


def _index_map(r: _Reader, name: str):
    """(voxel size, origin, rotation or None) of the map at the reader: index -> world =
    rotation @ (i * size) + origin, as OpenVDB's maps define it (math/Maps.h)."""
    kind = r.string()
    vec = lambda: np.array(struct.unpack("<3d", r.take(24)))  # noqa: E731
    if kind in ("ScaleTranslateMap", "UniformScaleTranslateMap"):
        origin, size = vec(), vec()
        return size, origin, None
    if kind in ("ScaleMap", "UniformScaleMap"):
        return vec(), np.zeros(3), None
    if kind == "TranslationMap":
        return np.ones(3), vec(), None
    if kind in ("AffineMap", "UnitaryMap"):
        m = np.frombuffer(r.take(128), "<f8").reshape(4, 4)
        linear = m[:3, :3].T                     # row vectors: world = i @ M[:3, :3] + M[3, :3]
        size = np.linalg.norm(linear, axis=0)
        if not np.all(np.isfinite(m)) or np.any(size <= 0):
            raise InputError(f"{r.path}: grid {name!r} has a degenerate transform matrix")
        rot = linear / size
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) or not np.allclose(m[:3, 3], 0, atol=1e-9):
            raise InputError(f"{r.path}: grid {name!r} has a sheared or projective transform; Sylva reads "
                             "rotations, scales and offsets only")
        return size, m[3, :3].copy(), rot
    raise InputError(f"{r.path}: grid {name!r} has a {kind or 'unnamed'} transform; Sylva reads linear maps "
                     "(scale, translation, affine) only")


def grid_list(path: str | os.PathLike) -> list[tuple[str, str, tuple]]:
    """(name, tree type, (voxel size, origin, rotation or None)) of every grid in
    the file, in file order: the header, the grid descriptors and each grid's
    transform, read without decompressing any voxel."""
    path = Path(path)
    out = []
    try:
        with open(path, "rb") as fh:
            r = _Reader(fh, path)
            head = fh.read(8)
            if len(head) < 8 or int.from_bytes(head, "little") != MAGIC:
                raise InputError(f"{path}: not an OpenVDB file (no VDB magic number)")
            version = r.u32()
            if version < 222:
                raise InputError(f"{path}: OpenVDB file version {version} predates 222, which Sylva reads")
            r.take(8)                                   # library version
            has_offsets = r.take(1)[0]
            r.take(36)                                  # uuid
            r.skip_metadata()
            count = struct.unpack("<i", r.take(4))[0]
            if not has_offsets and count:
                raise InputError(f"{path}: an OpenVDB stream without grid offsets; save it as a file")
            for _ in range(max(0, count)):
                name = r.string().split("\x1e")[0]
                tree = r.string()
                r.string()                              # instance parent
                grid_pos, _, end_pos = r.i64(), r.i64(), r.i64()
                fh.seek(grid_pos)
                r.u32()                                 # compression flags
                r.skip_metadata()
                out.append((name, tree, _index_map(r, name)))
                fh.seek(end_pos)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the OpenVDB file: {exc.strerror or exc}") from exc
    return out


def read_field(path: str | os.PathLike, name: str, index: int = 0) -> dict:
    """The index-th grid called `name` of a .vdb file, dense: the keyword
    arguments of a fields.Field (data, origin, spacing, frame, index_lo, background)."""
    path = Path(path)
    grids = grid_list(path)
    matches = [i for i, g in enumerate(grids) if g[0] == name]
    if not matches:
        known = ", ".join(g[0] for g in grids) or "none"
        raise InputError(f"{path}: no grid named {name!r} (grids: {known})")
    if not 0 <= index < len(matches):
        raise InputError(f"{path}: fieldIndex {index} but the file has {len(matches)} grid(s) named {name!r}")
    _, tree_type, (size, origin, rot) = grids[matches[index]]
    if tree_type not in SCALAR_TYPES:
        raise InputError(f"{path}: grid {name!r} is a {tree_type}; Sylva reads float, double, half and "
                         "vec3s grids")
    xuvdb = _libraries()
    try:
        with contextlib.redirect_stdout(None):
            grid = xuvdb.read_vdb(str(path), grid_name=name)[index]
    except Exception as exc:
        raise InputError(f"{path}: cannot read grid {name!r}: {exc}") from exc
    box = grid.bbox()
    components = SCALAR_TYPES[tree_type]
    if box is None:
        raise InputError(f"{path}: grid {name!r} has no active voxels")
    lo, hi = np.asarray(box[0], np.int64) - 1, np.asarray(box[1], np.int64) + 1
    shape = hi - lo + 1
    files.check_memory(float(np.prod(shape.astype(np.float64))) * 4 * components,
                       f"{path}: grid {name!r}, dense over its active box {' x '.join(map(str, shape))}")
    data, lo = grid.to_dense(bbox=(lo, hi))
    if components == 3:
        data = np.stack([data["x"], data["y"], data["z"]], axis=-1) if data.dtype.names else data
    background = np.asarray(grid.background, np.float64).reshape(-1)
    frame = None
    if rot is not None:
        frame = np.eye(4)
        frame[:3, :3], frame[:3, 3] = rot, origin
        origin = np.zeros(3)
    first = origin + lo * size
    return dict(data=np.ascontiguousarray(data, dtype=np.float32), origin=tuple(float(v) for v in first),
                spacing=tuple(float(v) for v in size), frame=frame, index_lo=tuple(int(v) for v in lo),
                background=tuple(float(v) for v in background))


def window(field, index_lo, shape):
    """A fields.Field's values over index_lo .. index_lo + shape - 1 (same map), background outside."""
    lo = np.asarray(index_lo, np.int64)
    shape = tuple(int(v) for v in shape)
    bg = np.asarray(field.background, np.float32)
    out = np.empty(shape + field.data.shape[3:], np.float32)
    out[...] = bg if field.data.ndim == 4 or bg.size == 1 else bg[0]
    src_lo = np.asarray(field.index_lo, np.int64)
    a = np.maximum(lo, src_lo)
    b = np.minimum(lo + shape, src_lo + np.asarray(field.data.shape[:3]))
    if np.all(b > a):
        dst = tuple(slice(int(x - y), int(z - y)) for x, y, z in zip(a, lo, b))
        src = tuple(slice(int(x - y), int(z - y)) for x, y, z in zip(a, src_lo, b))
        out[dst] = field.data[src]
    spacing = np.asarray(field.spacing)
    first = np.asarray(field.origin) + (lo - src_lo) * spacing
    return dataclasses.replace(field, data=out, origin=tuple(float(v) for v in first),
                               index_lo=tuple(int(v) for v in lo))


def write_grids(path: str | os.PathLike, arrays: dict[str, np.ndarray], origin, spacing,
                active: np.ndarray | None = None) -> Path:
    """Dense arrays on one axis-aligned grid (points at origin + i * spacing) as one .vdb file,
    a grid per array (3 components: vec3s), background 0, written under a temporary name and
    renamed. A voxel is active where `active` is true (default: where the density is non-zero,
    else where any array is), so the file is sparse; the map's translation is origin and the indices start at 0."""
    xuvdb = _libraries()
    path = Path(path)
    dims = next(iter(arrays.values())).shape[:3]
    if active is None and "density" in arrays and np.ndim(arrays["density"]) == 3:
        active = np.asarray(arrays["density"]) != 0
    elif active is None:
        active = np.zeros(dims, bool)
        for arr in arrays.values():
            active |= (arr != 0) if arr.ndim == 3 else np.any(arr != 0, axis=-1)
    grids = []
    for name, arr in arrays.items():
        if arr.shape[:3] != tuple(dims):
            raise ValueError(f"array {name!r} has shape {arr.shape}, grid is {dims}")
        grids.append(xuvdb.VdbGrid.from_dense(
            np.asarray(arr, np.float32), voxel_size=tuple(float(s) for s in spacing),
            origin_world=tuple(float(o) for o in origin), background=(0.0, 0.0, 0.0) if arr.ndim == 4 else 0.0,
            name=name, grid_class="fog volume" if arr.ndim == 3 else "unknown", leaf_log2=3, active=active))
    path.parent.mkdir(parents=True, exist_ok=True)
    with files.replacing(path, 0o666 & ~_umask()) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the temporary's name does not end in .vdb
        xuvdb.write_vdb(str(tmp), grids)
        # the header's file UUID (bytes 21..56) from the content, not at random: the same
        # grids give the same file, byte for byte (committed samples, caches keyed by hash)
        data = bytearray(tmp.read_bytes())
        data[21:57] = str(uuid.UUID(hashlib.sha256(bytes(data[57:])).hexdigest()[:32])).upper().encode()
        tmp.write_bytes(bytes(data))
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
