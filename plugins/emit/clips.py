"""The emit stage's clip set: every frame layer of a folder stitched into USD
value clips at ROOT, with the topology and manifest layers USD's clips want.

Frame layers (layer.py) and the stitch agree on ROOT; the topology key says
when the frame layers' prim hierarchy changed (and the topology layer must be
made again).
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from sylva.errors import InputError
from sylva.io import files

from sylva.method.billboards import ROOT  # noqa: F401  (frame layers and the stitch agree on it)
FRAME_LAYER_VERSION = 1   # bump when layer.py changes the frame layers' prims or properties


def topology_key(scene) -> str:
    """What a frame layer's prim hierarchy depends on: the instance count and
    the assets (one shadow and sky material each). Equal keys, equal topology."""
    h = hashlib.sha256(f"{FRAME_LAYER_VERSION}:{len(scene.instances)}:".encode())
    h.update(",".join(sorted({g.asset for g in scene.prototypes})).encode())
    return h.hexdigest()


def stitch(emit_dir: Path, stem: str, layers: list[Path], key: str) -> Path:
    """Stitch every frame layer in the folder into value clips; chunks emitted by
    concurrent tasks take turns (a lock), and the last one sees every frame."""
    import fcntl

    fd = os.open(emit_dir / f".{stem}.stitch.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        return _stitch(emit_dir, stem, layers, key)
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _frame_of(stem: str, path: Path) -> float | None:
    m = re.fullmatch(rf"{re.escape(stem)}\.emit\.(\d+(?:\.\d+)?)\.usda", path.name)
    return float(m.group(1)) if m else None


def _stitch(emit_dir: Path, stem: str, layers: list[Path], key: str) -> Path:
    """The clip set at /World/SylvaEmit over every frame layer in the folder.

    Every frame layer has the same prims and properties (layer.py), so USD's
    topology and manifest are made from one of them, and only when the
    topology key changes; the clip metadata (asset paths, times, active) comes
    from the file names. UsdUtils.StitchClips opened every frame layer on
    every call instead, which grew with the frames already in the folder."""
    from pxr import Sdf, Usd, UsdUtils

    from sylva.io.bakecache import export_layer, open_layer

    prim_path = Sdf.Path(ROOT)
    result = emit_dir / f"{stem}.emit.usda"
    topo_path = emit_dir / f"{stem}.emit.topology.usda"
    manifest_path = emit_dir / f"{stem}.emit.manifest.usda"
    clips = sorted((f, p) for p in {*layers, *emit_dir.glob(f"{stem}.emit.[0-9]*.usda")}
                   if (f := _frame_of(stem, p)) is not None)
    if not clips:
        raise InputError(f"{emit_dir}: no frame layers to stitch")
    newest = open_layer(layers[-1] if layers else clips[-1][1])
    if newest is None:
        raise InputError(f"{layers[-1] if layers else clips[-1][1]}: the newest frame layer does not parse; "
                         "emit that frame again")
    stage_info = {k: newest.pseudoRoot.GetInfo(k) for k in ("upAxis", "metersPerUnit")
                  if newest.pseudoRoot.HasInfo(k)}
    topo = open_layer(topo_path)
    if (topo is None or dict(topo.customLayerData).get("sylva:topologyKey") != key
            or open_layer(manifest_path) is None):
        # StitchClipsTopology saves the layer it fills: give it a temporary file
        tmp = files.temporary(topo_path)
        tmp.unlink()
        try:
            topo = Sdf.Layer.CreateNew(str(tmp))
            if not UsdUtils.StitchClipsTopology(topo, [newest.identifier]):
                raise InputError(f"{newest.identifier}: cannot make the clip topology")
            manifest = Usd.ClipsAPI.GenerateClipManifestFromLayers([newest], prim_path)
            for target in (topo, manifest):
                for k, v in stage_info.items():
                    target.pseudoRoot.SetInfo(k, v)
                target.defaultPrim = "World"
            topo.customLayerData = {"sylva:topologyKey": key}
            topo.ClearStartTimeCode()
            topo.ClearEndTimeCode()
            export_layer(manifest, manifest_path)
            export_layer(topo, topo_path)
        finally:
            tmp.unlink(missing_ok=True)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    clip = Usd.ClipsAPI(stage.OverridePrim(prim_path))
    clip.SetClipPrimPath(str(prim_path))
    clip.SetClipAssetPaths(Sdf.AssetPathArray([f"./{p.name}" for _, p in clips]))
    clip.SetClipManifestAssetPath(Sdf.AssetPath(f"./{manifest_path.name}"))
    clip.SetClipActive([(f, i) for i, (f, _) in enumerate(clips)])
    clip.SetClipTimes([(f, f) for f, _ in clips])
    del clip, stage        # the topology sublayer resolves beside the result file, not here
    layer.subLayerPaths.append(f"./{topo_path.name}")
    layer.startTimeCode, layer.endTimeCode = clips[0][0], clips[-1][0]
    for k, v in stage_info.items():
        layer.pseudoRoot.SetInfo(k, v)
    layer.defaultPrim = "World"
    return export_layer(layer, result)
