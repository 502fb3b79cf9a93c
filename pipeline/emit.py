"""`sylva emit`: per-frame view textures and billboard / shadow-card layers.

    sylva emit STAGE [--frames SPEC] [--bake-dir DIR] [--emit-dir DIR]

Needs a current bake (`sylva bake`, or `sylva render`, which runs both).
Writes under the emit folder (default: emit/ beside the stage) a frame layer
and a view atlas per frame, and <stem>.emit.usda: the frame layers stitched as
value clips at /World/SylvaEmit, with USD's topology and manifest
layers. Sublayer <stem>.emit.usda (and the bake overlay) in the shot to see the
billboards in any USD application; `sylva render` does that in its session
layer. Idempotent per frame: a frame whose inputs and atlas are unchanged is
left alone, so frames can be emitted per chunk as separate farm tasks.
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from . import bake as bake_mod
from . import checks, files, registry, scene_index, viewtex
from .errors import InputError

ROOT = "/World/SylvaEmit"
FRAME_LAYER_VERSION = 1   # bump when layer.py changes the frame layers' prims or properties


def default_emit_dir(stage_path) -> Path:
    return Path(stage_path).resolve().parent / "emit"


def open_with_bake(stage_path, bake_dir: Path):
    """The stage with the bake overlay in its session layer; InputError if unbaked."""
    overlay = bake_mod.overlay_path(stage_path, bake_dir)
    if not overlay.is_file():
        raise InputError(f"{stage_path}: no bake in {bake_dir} (run `sylva bake {stage_path}` first)")
    stage = scene_index.open_stage(stage_path)
    stage.GetSessionLayer().subLayerPaths.append(str(overlay))
    return stage


def load_bakes(scene, cache: dict, each_tile=None) -> dict:
    """BakedTree per asset of the scene, from the bake records; errors name the asset.

    A bake is checked (format, inputs, file hashes) when it is read into the
    cache; later frames use what was read and checked. Bakes are read on every
    core (OpenImageIO and hashlib release the GIL). each_tile: see
    viewtex.load_bake (what is kept of each tile, made as it is read)."""
    from concurrent.futures import ThreadPoolExecutor

    from .bakecache import BakePaths, trusted

    todo = {}
    for g in scene.prototypes:
        if not g.bake or not g.bake.get("atlas"):
            raise InputError(f"{g.root}: tree {g.asset!r} has no bake (run `sylva bake`)")
        key = (g.asset, g.bake["contentHash"])
        if key not in cache and key not in todo:
            todo[key] = (g, BakePaths(Path(g.bake["atlas"]).parent, g.asset))

    def load(g, paths):
        ok, why = trusted(paths, g.bake["contentHash"])
        if not ok:
            raise InputError(f"{g.root}: the bake of {g.asset!r} is not usable ({why}); run `sylva bake`")
        return viewtex.load_bake(paths.atlas, paths.shadow, paths.sky, each_tile=each_tile)

    if todo:
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            jobs = {key: pool.submit(load, *job) for key, job in todo.items()}
        for key in todo:            # in the scene's order: the first bad bake is the one named
            cache[key] = jobs[key].result()
    return {g.asset: cache[(g.asset, g.bake["contentHash"])] for g in scene.prototypes}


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

    from .bakecache import export_layer, open_layer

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


def emit(stage_path, frames_spec=None, *, bake_dir=None, emit_dir=None, camera=None, resolution=None,
         settings=None, out=print, bake_cache=None, lod_target=None, supersample=None, stage=None):
    """Emit the frames of frames_spec; returns (frame results, the clips layer).

    stage: the stage already open with this bake's overlay (open_with_bake),
    to be read instead of opening it again (a render of many frames keeps one)."""
    checks.folder(bake_dir, "--bake-dir")
    checks.folder(emit_dir, "--emit-dir")
    checks.resolution(resolution)
    if lod_target is not None:
        checks.positive(lod_target, "--lod-target", "texels per screen pixel")
    bake_dir = Path(bake_dir) if bake_dir else bake_mod.default_bake_dir(stage_path)
    emit_dir = Path(emit_dir) if emit_dir else default_emit_dir(stage_path)
    stage = stage if stage is not None else open_with_bake(stage_path, bake_dir)
    frames = bake_mod.frames_of(stage, frames_spec)
    plugin = registry.load("emit", "stage")
    cache = {} if bake_cache is None else bake_cache
    stem = Path(stage_path).stem
    results, warned = [], set()
    for frame in frames:
        scene = scene_index.read_scene(stage, frame, camera=camera, resolution=resolution, settings=settings)
        extra = {} if supersample is None else {"supersample": int(supersample)}
        context = plugin.EmitContext(scene=scene, bakes=load_bakes(scene, cache), emit_dir=emit_dir, stem=stem, **extra,
                                     lod_target=lod_target)
        result = plugin.run(context, frame)
        for w in context.warnings:
            if w.split(":")[0] not in warned:
                warned.add(w.split(":")[0])
                out(f"warning: {w}")
        results.append(result)
        if result.emitted:
            out(f"frame {frame:g}: {result.visible} billboards from {result.textures} textures "
                f"({result.reused} from earlier frames, {result.culled} culled, {result.inside} with the camera "
                f"inside), {result.seconds:.2f} s "
                f"-> {result.layer}")
        else:
            out(f"frame {frame:g}: up to date -> {result.layer}")
    clips = stitch(emit_dir, stem, [r.layer for r in results], topology_key(scene))
    out(f"clips: {clips}")
    return results, clips
