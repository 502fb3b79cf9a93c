"""The bake cache: content hashes, bake layers, and the checks that decide
whether a bake on disk can be trusted.

A bake is trusted only when its bake layer records the content hash of the
current inputs, the format version matches, and the atlas, shadow and sky files
hash to what the layer recorded. Files are written atlas, shadows, then layer, each
under a temporary name and renamed, so a bake killed at any point leaves
either the old trusted bake or one that the next run rejects.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import files

FORMAT_VERSION = 4     # 3: UsdLux light units, the dome integrated over directions, exact sun shadows;
#                        4: the atlas holds the dome's share of the colour (sky.R sky.G sky.B)


def sha256_bytes(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else np.ascontiguousarray(part).tobytes())
    return h.hexdigest()


_FILE_HASHES: dict = {}


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's bytes; remembered per (path, size, mtime) in this process."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    if key not in _FILE_HASHES:
        _FILE_HASHES[key] = _sha256_file(path)
    return _FILE_HASHES[key]


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_CODE_HASH: list = []


def pixel_sources_hash(bake: bool = True) -> str:
    """SHA-256 of the source that makes the volume renderer's pixels: the light
    (packing), the renderer (render/volume) and its delegate, with `bake` the bake plugin, and the kernel
    modules those import (directly or through other kernels; kernels/__init__'s
    compile flags included). Kernels only the impostors run (blend, the
    billboards) are not in it: editing them neither stales a bake nor a cached
    reference render."""
    import ast
    import importlib.util

    def source(name):          # found, not imported: the bake plugin imports this module
        return Path(importlib.util.find_spec(name).origin).resolve()

    kernels = source("sylva.kernels").parent

    def kernel_imports(path: Path) -> set:
        out = set()
        inside = path.parent == kernels
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level == 1 and inside:
                mod = "sylva.kernels" + (f".{node.module}" if node.module else "")
            elif node.level == 0 and (node.module or "").startswith("sylva.kernels"):
                mod = node.module
            else:
                continue
            out.add(mod)
            if mod == "sylva.kernels":      # `from sylva.kernels import dome`: submodules by name
                out.update(f"sylva.kernels.{a.name}" for a in node.names if (kernels / f"{a.name}.py").exists())
        return out

    names = ("sylva.method.packing", "sylva.render.volume", "sylva.plugins.volume") + \
        (("sylva.plugins.bake",) if bake else ())
    files_ = {source(n) for n in names}
    todo = list(files_)
    while todo:
        for mod in kernel_imports(todo.pop()):
            f = source(mod)
            if f not in files_:
                files_.add(f)
                todo.append(f)
    h = hashlib.sha256()
    top = kernels.parent.parent
    for f in sorted(files_, key=lambda f: (f.parent != kernels, str(f.relative_to(top)))):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def code_hash() -> str:
    """SHA-256 of the source that makes a bake's pixels: the kernels, the light
    (packing), the volume delegate and the bake plugin. Any change to it makes
    every bake stale, so an upgraded Sylva never reuses a bake of older code."""
    if not _CODE_HASH:
        _CODE_HASH.append(pixel_sources_hash(bake=True))
    return _CODE_HASH[0]


def input_hashes(grids, sun_local, sun_radiance, sky_radiance, grid, nodes, resolution, settings,
                 sun_variants=(), dome_key: str = "", other_suns=()) -> dict[str, str]:
    """A hash per input of one prototype's bake, by name (dome_key: a textured
    dome's, in the prototype's frame; a constant dome is its sky_radiance;
    other_suns: (direction in the own frame, irradiance) of each other
    DistantLight direction, each baked alone into its own atlas)."""
    f64 = lambda *v: np.asarray(v, np.float64)  # noqa: E731
    extra = {"dome": sha256_bytes(dome_key.encode())} if dome_key else {}
    if len(other_suns):
        extra["otherSuns"] = sha256_bytes(*(np.concatenate([np.round(f64(*d), 9), f64(*e)]) for d, e in other_suns))
    return {**extra,
        "density": sha256_bytes(grids.density, f64(*grids.origin, *grids.spacing)),
        "color": sha256_bytes(grids.color),
        "gamma": sha256_bytes(f64(grids.gamma)),
        "shading": sha256_bytes(grids.shading.encode(), f64(grids.anisotropy)),
        "sun": sha256_bytes(np.round(f64(*sun_local), 9), f64(*sun_radiance), f64(*sky_radiance),
                            np.round(np.asarray(sun_variants, np.float64).reshape(-1), 9)),
        "grid": sha256_bytes(f64(grid.az_step, grid.el_step), *((b"octahedral", np.int64(grid.octa_size))
                                                                 if grid.octahedral else ())),
        "cells": sha256_bytes(np.asarray(sorted(nodes), np.int64).reshape(-1, 2)),
        "resolution": sha256_bytes(np.int64(resolution)),
        "march": sha256_bytes(f64(settings["step"], settings["light_step"])),
        "light": sha256_bytes(repr([settings.get(k) for k in ("sky_directions", "sky_stride", "sun_shadows",
                                                              "exact_above")]).encode()),
        "formatVersion": sha256_bytes(np.int64(FORMAT_VERSION)),
        "code": code_hash(),
    }


def content_hash(hashes: dict[str, str]) -> str:
    return sha256_bytes("".join(f"{k}={v};" for k, v in sorted(hashes.items())).encode())


@dataclass(frozen=True)
class BakePaths:
    folder: Path
    asset: str

    @property
    def atlas(self) -> Path:
        return self.folder / f"{self.asset}.atlas.exr"

    @property
    def shadow(self) -> Path:
        return self.folder / f"{self.asset}.shadow.exr"

    @property
    def sky(self) -> Path:
        return self.folder / f"{self.asset}.sky.exr"

    @property
    def layer(self) -> Path:
        return self.folder / f"{self.asset}.bake.usda"

    def sun_atlas(self, k: int) -> Path:
        """The atlas of the same views lit by the k-th other DistantLight direction alone (k from 1)."""
        return self.folder / f"{self.asset}.sun{k}.atlas.exr"


def open_layer(path: Path):
    """A cache layer (bake, emit frame, clip topology) as it is on disk now, or
    None when it is missing or does not parse (garbage, empty, cut short): the
    caller treats it as stale and writes it again."""
    from pxr import Sdf, Tf

    if not Path(path).is_file():
        return None
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
        if layer is None:
            return None
        layer.Reload()
    except Tf.ErrorException:
        return None
    return layer


def read_layer(paths: BakePaths) -> dict | None:
    """What a bake layer records, or None if it is missing or unreadable."""
    layer = open_layer(paths.layer)
    if layer is None:
        return None
    prim = layer.GetPrimAtPath(f"/{paths.asset}")
    if prim is None:
        return None
    attrs = {name: prim.attributes[name].default for name in prim.attributes.keys()}
    return {"attrs": attrs, "data": dict(layer.customLayerData)}


def discard(paths: BakePaths) -> None:
    """Make a bake untrusted (its bake layer removed), so the next bake makes it again."""
    try:
        paths.layer.unlink()
    except FileNotFoundError:
        pass


def prune_sun_atlases(paths: BakePaths, keep: int) -> None:
    """Remove the atlases of other suns beyond the first `keep` (a stage that
    lost a DistantLight) and the blend mode's levels kept beside them."""
    import re

    for f in paths.folder.glob(f"{paths.asset}.sun*.*"):
        m = re.fullmatch(re.escape(paths.asset) + r"\.sun(\d+)\.(atlas\.exr|levels\.npy|levels\.json)", f.name)
        if m and int(m.group(1)) > keep:
            f.unlink(missing_ok=True)


def trusted(paths: BakePaths, expected_hash: str) -> tuple[bool, str]:
    """(True, '') if the bake on disk is current and intact, else (False, why)."""
    record = read_layer(paths)
    if record is None:
        return False, "bake layer unreadable" if paths.layer.is_file() else "no bake layer"
    attrs, data = record["attrs"], record["data"]
    if attrs.get("sylva:bake:formatVersion") != FORMAT_VERSION:
        return False, "format version differs"
    if attrs.get("sylva:bake:contentHash") != expected_hash:
        return False, "inputs changed"
    suns = list(data.get("sunAtlasSha256") or [])
    for path, digest in ((paths.atlas, data.get("atlasSha256")), (paths.shadow, data.get("shadowSha256")),
                         (paths.sky, data.get("skySha256")),
                         *((paths.sun_atlas(k + 1), d) for k, d in enumerate(suns))):
        if not path.is_file():
            return False, f"{path.name} missing"
        if sha256_file(path) != digest:
            return False, f"{path.name} altered or truncated"
    return True, ""


def export_layer(layer, path: Path) -> Path:
    """Write an Sdf layer to `path` under a temporary name beside it, then rename.

    If this process has the file's layer open (a stage of an earlier frame
    sublayers it), that layer is reloaded: Sdf keeps one layer per file, and
    a stage opened next would otherwise get the stale copy."""
    from pxr import Sdf

    path = Path(path)
    with files.replacing(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OSError(f"cannot write {path}")
    loaded = Sdf.Layer.Find(str(path))
    if loaded is not None and loaded != layer:
        loaded.Reload(force=True)
    return path


def write_layer(paths: BakePaths, values: dict, data: dict) -> Path:
    """The bake layer: `over "<asset>"` with SylvaBakeCacheAPI and its values."""
    from pxr import Usd

    stage = Usd.Stage.CreateInMemory()
    prim = stage.OverridePrim(f"/{paths.asset}")
    prim.ApplyAPI("SylvaBakeCacheAPI")
    for name, value in values.items():
        attr = prim.GetAttribute(name)
        if not attr:
            raise KeyError(f"SylvaBakeCacheAPI has no attribute {name}")
        attr.Set(value)
    layer = stage.GetRootLayer()
    layer.defaultPrim = paths.asset
    layer.customLayerData = data
    return export_layer(layer, paths.layer)


def write_overlay(path: Path, entries: list[tuple[str, str]]) -> Path:
    """A shot-level layer that references each prototype's bake layer.

    entries: (prototype root prim path, bake layer path relative to `path`).
    Its content depends only on the stage, so concurrent bakes write the same
    file; a file that already holds it is left alone (a re-bake of an
    unchanged shot writes nothing, and a read-only published bake is used)."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(".usda")   # authored as specs: nothing to resolve here
    for prim_path, layer_rel in sorted(entries):
        spec = Sdf.CreatePrimInLayer(layer, prim_path)
        for parent in Sdf.Path(prim_path).GetPrefixes():
            layer.GetPrimAtPath(parent).specifier = Sdf.SpecifierOver
        spec.referenceList.Prepend(Sdf.Reference(layer_rel))
    path = Path(path)
    try:
        if path.read_text() == layer.ExportToString():
            return path
    except (OSError, UnicodeDecodeError):
        pass
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        export_layer(layer, path)
    except OSError as exc:
        raise InputError(f"{path}: cannot write the bake overlay: {exc.strerror or exc}") from exc
    return path


def header_json(value) -> str:
    return json.dumps(value, separators=(",", ":"))
