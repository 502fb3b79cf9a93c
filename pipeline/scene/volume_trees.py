"""Volume trees on a stage: a Volume with SylvaVolumeTreeAPI and its
SylvaTextureAsset fields, read into TreeGrids (part of the scene index).

Field files are loaded once per (file, array, modification time) and shared
by every instance of a prototype. Errors name the prim, attribute and file.
"""
from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from sylva.errors import InputError
from sylva.scene import fields
from sylva.scene.records import TreeGrids

SHADINGS = ("isotropic", "henyeyGreenstein")     # sylva:shading's allowedTokens


@lru_cache(maxsize=64)
def _load(path: str, name: str, fmt: str, index: int, mtime_ns: int) -> fields.Field:
    return fields.read_field(path, name, fmt, index)


FIELD_TYPES = ("SylvaTextureAsset", "OpenVDBAsset")


def load_field_asset(asset_prim, time=None) -> tuple[fields.Field, str]:
    """Read the file of a SylvaTextureAsset or OpenVDBAsset prim; errors name
    the prim and file. An OpenVDBAsset names its grid by fieldName (default:
    the prim's name) and, among grids of that name, fieldIndex (default 0)."""
    from pxr import Usd

    where = f"{asset_prim.GetPath()}"
    kind = asset_prim.GetTypeName()
    if kind not in FIELD_TYPES:
        raise InputError(f"{where}: field target is a {kind or 'typeless prim'}, "
                         "expected SylvaTextureAsset or OpenVDBAsset")
    time = Usd.TimeCode.Default() if time is None else time
    attr = asset_prim.GetAttribute("filePath")
    value = attr.Get(time)
    if value is None or not value.path:
        raise InputError(f"{where}.filePath: no field file authored")
    path = value.resolvedPath
    if not path or not os.path.isfile(path):
        raise InputError(f"{where}.filePath: field file {value.path!r} not found")
    name = asset_prim.GetAttribute("fieldName").Get(time) or asset_prim.GetName()
    if kind == "OpenVDBAsset":
        fmt = "vdb"
        index = asset_prim.GetAttribute("fieldIndex").Get(time)
        index = 0 if index is None else int(index)
        if index < 0:
            raise InputError(f"{where}.fieldIndex: {index} must not be negative")
    else:
        fmt = asset_prim.GetAttribute("format").Get(time) or "auto"
        index = 0
    try:
        field = _load(path, str(name), str(fmt), index, os.stat(path).st_mtime_ns)
    except InputError as exc:
        raise InputError(f"{where}.filePath: {exc}") from exc
    return field, path


def _same_grid_map(a: fields.Field, b: fields.Field) -> bool:
    fa = np.eye(4) if a.frame is None else a.frame
    fb = np.eye(4) if b.frame is None else b.frame
    return (np.allclose(a.spacing, b.spacing, rtol=1e-9) and np.allclose(fa, fb, atol=1e-12)
            and np.allclose(np.asarray(a.origin) - np.asarray(a.index_lo) * np.asarray(a.spacing),
                            np.asarray(b.origin) - np.asarray(b.index_lo) * np.asarray(b.spacing), atol=1e-9))


def read_tree_grids(volume_prim, time=None) -> TreeGrids:
    """Density and colour of a Volume with SylvaVolumeTreeAPI, checked."""
    from pxr import UsdVol

    where = str(volume_prim.GetPath())
    if not volume_prim.HasAPI("SylvaVolumeTreeAPI"):
        raise InputError(f"{where}: not a Sylva tree (SylvaVolumeTreeAPI not applied)")
    vol = UsdVol.Volume(volume_prim)
    get = lambda n: volume_prim.GetAttribute(n).Get()  # noqa: E731
    dens_rel = get("sylva:densityField") or "density"
    col_rel = get("sylva:colorField") or "color"
    field_paths = vol.GetFieldPaths()
    if dens_rel not in field_paths:
        raise InputError(f"{where}.field:{dens_rel}: the tree has no density field relationship")
    stage = volume_prim.GetStage()
    dprim = stage.GetPrimAtPath(field_paths[dens_rel])
    if not dprim:
        raise InputError(f"{where}.field:{dens_rel}: target {field_paths[dens_rel]} does not exist")
    density, dpath = load_field_asset(dprim, time)
    fields.check_values(density, f"{dprim.GetPath()} ({dpath})", components=1)
    if any(v != 0 for v in density.background):
        raise InputError(f"{dprim.GetPath()} ({dpath}): density background {density.background[0]:g} fills all "
                         "space outside the active voxels; a tree's density background must be 0")
    scale = dprim.GetAttribute("densityScale").Get()
    if scale is not None and not (np.isfinite(scale) and scale >= 0):
        raise InputError(f"{dprim.GetPath()}.densityScale: {scale} must be finite and non-negative")
    dens = density.data if scale in (None, 1.0) else density.data * np.float32(scale)
    sources = [dpath]
    albedo = np.asarray(get("sylva:albedo") or (1, 1, 1), dtype=np.float32)
    if not (np.all(np.isfinite(albedo)) and np.all(albedo >= 0)):
        raise InputError(f"{where}.sylva:albedo: {tuple(albedo.tolist())} must be finite and non-negative")
    if col_rel not in field_paths and col_rel == "color" and "Cd" in field_paths:
        col_rel = "Cd"                   # Houdini's name for a colour field
    if col_rel in field_paths:
        cprim = stage.GetPrimAtPath(field_paths[col_rel])
        if not cprim:
            raise InputError(f"{where}.field:{col_rel}: target {field_paths[col_rel]} does not exist")
        color, cpath = load_field_asset(cprim, time)
        if color.index_lo is not None and density.index_lo is not None:
            # two OpenVDB grids: each dense over its own active box; on one index map,
            # the colour is read over the density's box (its background elsewhere)
            if not _same_grid_map(color, density):
                raise InputError(f"{cprim.GetPath()} ({cpath}): colour grid's transform differs from the "
                                 f"density grid's ({dpath}); they must share one index map")
            from sylva.io import vdb

            color = vdb.window(color, density.index_lo, density.dims)
        fields.check_values(color, f"{cprim.GetPath()} ({cpath})", components=3)
        if color.dims != density.dims:
            raise InputError(f"{cprim.GetPath()} ({cpath}): colour grid {color.dims} differs from "
                             f"density grid {density.dims}")
        col = _tinted(color.data, albedo)
        sources.append(cpath)
    else:
        col = _tinted(None, albedo, density.dims)
    gamma = float(get("sylva:gamma") if get("sylva:gamma") is not None else 4.0)
    if not np.isfinite(gamma) or gamma <= 0:
        raise InputError(f"{where}.sylva:gamma: {gamma} must be finite and positive (at 0 the tree would not "
                         "be seen: deactivate or hide the prim instead)")
    shading = str(get("sylva:shading") or "isotropic")
    if shading not in SHADINGS:
        raise InputError(f"{where}.sylva:shading: {shading!r} is not a shading Sylva knows; "
                         f"known: {', '.join(SHADINGS)}")
    g = float(get("sylva:anisotropy") or 0.0)
    if not -1 < g < 1:
        raise InputError(f"{where}.sylva:anisotropy: {g} must lie in (-1, 1)")
    return TreeGrids(prim=where, density=np.ascontiguousarray(dens, dtype=np.float32),
                     color=np.ascontiguousarray(col, dtype=np.float32), origin=density.origin,
                     spacing=density.spacing, frame=density.frame, gamma=gamma, shading=shading,
                     anisotropy=g, source=tuple(sources))


_TINTED: dict = {}     # (id of the colour field's data, albedo, dims) -> (that data, the tinted colour)


def _tinted(data, albedo, dims=None) -> np.ndarray:
    """The colour grid times the albedo (or the albedo everywhere, with no colour
    field), float32: the same array for every read of the same field data and
    albedo (the field cache hands out the same data), so a job's frames share
    it and what is packed from it (render/volume._packed)."""
    key = (id(data), albedo.tobytes(), dims)
    hit = _TINTED.get(key)
    if hit is None or hit[0] is not data:
        if len(_TINTED) >= 64:
            _TINTED.clear()
        made = data * albedo if data is not None else np.broadcast_to(albedo, tuple(dims) + (3,))
        hit = _TINTED[key] = (data, np.ascontiguousarray(made, dtype=np.float32))
    return hit[1]


def find_volume_trees(root_prim):
    """Volume prims with SylvaVolumeTreeAPI at or under root_prim (instance proxies included)."""
    from pxr import Usd

    out = []
    for prim in Usd.PrimRange(root_prim, Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        if prim.GetTypeName() == "Volume" and prim.HasAPI("SylvaVolumeTreeAPI"):
            out.append(prim)
    return out
