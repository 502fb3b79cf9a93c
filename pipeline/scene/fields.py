"""Reading and writing dense 3D texture fields (.vti through pyvista, .npz).

Arrays are indexed [i, j, k] along the grid's x, y, z axes (scalars have shape
(nx, ny, nz), colours (nx, ny, nz, 3)). Values sit on the grid points, so the
field spans origin .. origin + (dims - 1) * spacing in the prim's local space,
in world units.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import files

FORMATS = ("vti", "npz", "vdb")
VDB_NAMES = {"color": "Cd"}          # array name -> grid name in a .vdb


@dataclass(frozen=True)
class Field:
    """One field of a 3D texture: values on a regular grid of points."""

    data: np.ndarray
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    frame: np.ndarray | None = None      # 4x4 grid frame -> local space (a rotated OpenVDB grid), else None
    index_lo: tuple[int, int, int] | None = None   # OpenVDB index of data[0, 0, 0]
    background: tuple[float, ...] = (0.0,)         # OpenVDB: the value outside the active region

    @property
    def dims(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.data.shape[:3])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(self.origin, dtype=np.float64)
        hi = lo + (np.asarray(self.dims) - 1) * np.asarray(self.spacing, dtype=np.float64)
        return lo, hi


def detect_format(path: str | os.PathLike, fmt: str = "auto") -> str:
    if fmt != "auto":
        if fmt not in FORMATS:
            raise InputError(f"{path}: unknown field format {fmt!r}; known: {', '.join(FORMATS)}")
        return fmt
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in FORMATS:
        raise InputError(f"{path}: cannot tell the field format from the extension; use .vti, .npz or .vdb")
    return ext


def _grid_from_vtk(grid, path, name) -> Field:
    """Field `name` of a vtkImageData (point data, VTK's x-fastest order)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    points = grid.GetPointData()
    array = points.GetArray(name)
    if array is None:
        known = ", ".join(points.GetArrayName(i) for i in range(points.GetNumberOfArrays())) or "none"
        raise InputError(f"{path}: no point-data array {name!r} (arrays: {known})")
    dims = tuple(int(n) for n in grid.GetDimensions())
    values = vtk_to_numpy(array)
    if values.ndim == 1:
        data = values.reshape(dims, order="F")
    else:
        data = values.reshape(dims + (values.shape[1],), order="F")
    return Field(np.ascontiguousarray(data, dtype=np.float32),
                 tuple(float(v) for v in grid.GetOrigin()), tuple(float(v) for v in grid.GetSpacing()))


VTI_BYTES_PER_POINT = 64     # the file's float32 arrays (density, colour) as VTK decodes them and as copied
_EXTENT = re.compile(rb'WholeExtent="\s*(-?\d+)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)\s*"')


def _read_vti(path: Path):
    """A .vti read by VTK's XML reader (the library under pyvista; its reader
    alone, as pyvista's import costs a render process 0.3 s more) once its
    header says what it holds: the grid's size is checked against the memory
    available before VTK allocates it, and VTK's own error output is caught
    and summarised in one line naming the file. The vtkImageData."""
    from vtkmodules.vtkCommonCore import (
        vtkLogger,
        vtkOutputWindow,
        vtkStringOutputWindow,
    )
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader

    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    m = _EXTENT.search(head)
    if b"<VTKFile" not in head or b'type="ImageData"' not in head or m is None:
        raise InputError(f"{path}: not a VTK XML image file (.vti): no ImageData header")
    lo, hi = np.array(m.groups()[0::2], np.int64), np.array(m.groups()[1::2], np.int64)
    dims = hi - lo + 1
    if np.any(dims < 1):
        raise InputError(f"{path}: WholeExtent {' '.join(g.decode() for g in m.groups())} is empty")
    files.check_memory(float(np.prod(dims.astype(np.float64))) * VTI_BYTES_PER_POINT,
                       f"{path}: a {dims[0]} x {dims[1]} x {dims[2]} grid")
    window = vtkStringOutputWindow()
    previous = vtkOutputWindow.GetInstance()
    verbosity = vtkLogger.GetCurrentVerbosityCutoff()
    vtkOutputWindow.SetInstance(window)
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)    # VTK 9 also logs errors to stderr itself
    try:
        reader = vtkXMLImageDataReader()
        reader.SetFileName(str(path))
        reader.Update()
        grid, raised = reader.GetOutput(), ""
        if reader.GetErrorCode():
            raised = f"VTK error code {reader.GetErrorCode()}"
    except Exception as exc:  # noqa: BLE001  (VTK's wrappers raise on some of what it reports)
        grid, raised = None, str(exc)
    finally:
        vtkOutputWindow.SetInstance(previous)
        vtkLogger.SetStderrVerbosity(verbosity)
    errors = [" ".join(chunk.split()) for chunk in window.GetOutput().split("ERROR:")[1:]]
    errors = [re.sub(r"^In \S+, line \d+ \w+ \(0x[0-9a-f]+\): ", "", e) for e in errors] or ([raised] if raised else [])
    if errors or grid is None or tuple(int(n) for n in grid.GetDimensions()) != tuple(int(n) for n in dims):
        detail = errors[0] if errors else "the data do not match the header"
        more = f" (and {len(errors) - 1} more VTK errors)" if len(errors) > 1 else ""
        raise InputError(f"{path}: cannot read the VTK image (truncated or corrupt?): {detail[:160]}{more}")
    return grid


def read_field(path: str | os.PathLike, name: str, fmt: str = "auto", index: int = 0) -> Field:
    """Read array `name` from a .vti or .npz file, or the index-th grid `name`
    of a .vdb file; raises InputError naming the file."""
    path = Path(path)
    fmt = detect_format(path, fmt)
    if not path.is_file():
        raise InputError(f"{path}: field file does not exist")
    if fmt == "vdb":
        from sylva.io import vdb

        return Field(**vdb.read_field(path, name, index))
    try:
        if fmt == "vti":
            return _grid_from_vtk(_read_vti(path), path, name)
        with np.load(path, allow_pickle=False) as npz:
            if name not in npz:
                raise InputError(f"{path}: no array {name!r} (arrays: {', '.join(npz.files)})")
            data = np.ascontiguousarray(npz[name], dtype=np.float32)
            origin = tuple(float(v) for v in npz["origin"]) if "origin" in npz else (0.0, 0.0, 0.0)
            spacing = tuple(float(v) for v in npz["spacing"]) if "spacing" in npz else (1.0, 1.0, 1.0)
            return Field(data, origin, spacing)
    except InputError:
        raise
    except Exception as exc:  # a truncated or foreign file: say which one
        raise InputError(f"{path}: cannot read field {name!r}: {exc}") from exc


def check_values(field: Field, where: str, *, components: int) -> None:
    """Raise InputError unless the field is finite, non-negative and shaped right."""
    data = field.data
    want = 3 if components == 1 else 4
    if data.ndim != want or (components > 1 and data.shape[3] != components):
        raise InputError(f"{where}: expected {components}-component values on a 3D grid, got shape {data.shape}")
    if min(field.dims) < 2:
        raise InputError(f"{where}: grid {field.dims} needs at least 2 points on every axis")
    if not np.all(np.isfinite(data)):
        bad = np.argwhere(~np.isfinite(data))[0][:3]
        raise InputError(f"{where}: non-finite value (NaN or inf) at voxel {tuple(int(v) for v in bad)}")
    if np.any(data < 0):
        bad = np.argwhere(data < 0)[0][:3]
        raise InputError(f"{where}: negative value at voxel {tuple(int(v) for v in bad)}")
    if any(s <= 0 or not np.isfinite(s) for s in field.spacing):
        raise InputError(f"{where}: spacing {field.spacing} must be positive")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_fields(path: str | os.PathLike, arrays: dict[str, np.ndarray],
                 origin, spacing, fmt: str = "auto") -> Path:
    """Write named arrays on one grid to .vti, .npz or .vdb, under a temporary name then
    renamed. In a .vdb the colour grid is called Cd, as Houdini names it."""
    path = Path(path)
    fmt = detect_format(path, fmt)
    if fmt == "vdb":
        from sylva.io import vdb

        return vdb.write_grids(path, {VDB_NAMES.get(k, k): v for k, v in arrays.items()}, origin, spacing)
    dims = next(iter(arrays.values())).shape[:3]
    path.parent.mkdir(parents=True, exist_ok=True)
    with files.replacing(path, 0o666 & ~_umask()) as tmp:
        if fmt == "vti":
            import pyvista as pv

            grid = pv.ImageData(dimensions=dims, spacing=tuple(spacing), origin=tuple(origin))
            for name, arr in arrays.items():
                if arr.shape[:3] != dims:
                    raise ValueError(f"array {name!r} has shape {arr.shape}, grid is {dims}")
                flat = arr.reshape(int(np.prod(dims)), -1, order="F") if arr.ndim == 4 else arr.ravel(order="F")
                grid.point_data[name] = np.ascontiguousarray(flat, dtype=np.float32)
            grid.save(str(tmp), binary=True, compression="zlib")
        else:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, origin=np.asarray(origin, np.float64),
                                    spacing=np.asarray(spacing, np.float64),
                                    **{k: np.asarray(v, np.float32) for k, v in arrays.items()})
    return path
