"""`sylva emit`: per-frame view textures and billboard / shadow-card layers.

    sylva emit STAGE [--frames SPEC] [--bake-dir DIR] [--emit-dir DIR]

Needs a current bake (`sylva bake`, or `sylva render`, which runs both).
Writes under the emit folder (default: emit/ beside the stage) a frame layer
and a view atlas per frame, and <stem>.emit.usda: the frame layers stitched as
value clips (UsdUtils.StitchClips) at /World/SylvaEmit, with its topology
layer. Sublayer <stem>.emit.usda (and the bake overlay) in the shot to see the
billboards in any USD application; `sylva render` does that in its session
layer. Idempotent per frame: a frame whose inputs and atlas are unchanged is
left alone, so frames can be emitted per chunk as separate farm tasks.
"""
from __future__ import annotations

from pathlib import Path

from . import bake as bake_mod
from . import registry, scene_index, viewtex
from .errors import InputError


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


def load_bakes(scene, cache: dict) -> dict:
    """BakedTree per asset of the scene, from the bake records; errors name the asset."""
    from .bakecache import BakePaths, trusted

    out = {}
    for g in scene.prototypes:
        if g.asset in out:
            continue
        if not g.bake or not g.bake.get("atlas"):
            raise InputError(f"{g.root}: tree {g.asset!r} has no bake (run `sylva bake`)")
        paths = BakePaths(Path(g.bake["atlas"]).parent, g.asset)
        ok, why = trusted(paths, g.bake["contentHash"])
        if not ok:
            raise InputError(f"{g.root}: the bake of {g.asset!r} is not usable ({why}); run `sylva bake`")
        key = (g.asset, g.bake["contentHash"])
        if key not in cache:
            cache[key] = viewtex.load_bake(paths.atlas, paths.shadow, paths.sky)
        out[g.asset] = cache[key]
    return out


def stitch(emit_dir: Path, stem: str, layers: list[Path]) -> Path:
    """Stitch every frame layer in the folder into value clips; chunks emitted by
    concurrent tasks take turns (a lock), and the last one sees every frame."""
    import fcntl
    import os

    fd = os.open(emit_dir / f".{stem}.stitch.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        return _stitch(emit_dir, stem, layers)
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _stitch(emit_dir: Path, stem: str, layers: list[Path]) -> Path:
    from pxr import Sdf, UsdUtils

    result = emit_dir / f"{stem}.emit.usda"
    layer = Sdf.Layer.FindOrOpen(str(result)) if result.exists() else Sdf.Layer.CreateNew(str(result))
    layer.Clear()
    all_layers = sorted({*layers, *emit_dir.glob(f"{stem}.emit.[0-9]*.usda")}, key=str)
    UsdUtils.StitchClips(layer, [str(p) for p in all_layers], "/World/SylvaEmit")
    first = Sdf.Layer.FindOrOpen(str(all_layers[0]))
    # the clip set's own layers carry the shot's stage metadata too
    for path in (result, emit_dir / f"{stem}.emit.topology.usda", emit_dir / f"{stem}.emit.manifest.usda"):
        target = layer if path == result else Sdf.Layer.FindOrOpen(str(path))
        if target is None:
            continue
        for key in ("upAxis", "metersPerUnit"):
            if first.pseudoRoot.HasInfo(key):
                target.pseudoRoot.SetInfo(key, first.pseudoRoot.GetInfo(key))
        target.defaultPrim = "World"
        target.Save()
    return result


def emit(stage_path, frames_spec=None, *, bake_dir=None, emit_dir=None, camera=None, resolution=None,
         settings=None, out=print, bake_cache=None, lod_target=None):
    bake_dir = Path(bake_dir) if bake_dir else bake_mod.default_bake_dir(stage_path)
    emit_dir = Path(emit_dir) if emit_dir else default_emit_dir(stage_path)
    if lod_target is not None and not lod_target > 0:
        raise InputError(f"--lod-target {lod_target}: must be positive (texels per screen pixel)")
    stage = open_with_bake(stage_path, bake_dir)
    frames = bake_mod.frames_of(stage, frames_spec)
    plugin = registry.load("emit", "stage")
    cache = {} if bake_cache is None else bake_cache
    stem = Path(stage_path).stem
    results, warned = [], set()
    for frame in frames:
        scene = scene_index.read_scene(stage, frame, camera=camera, resolution=resolution, settings=settings)
        context = plugin.EmitContext(scene=scene, bakes=load_bakes(scene, cache), emit_dir=emit_dir, stem=stem,
                                     lod_target=lod_target)
        result = plugin.run(context, frame)
        for w in context.warnings:
            if w.split(":")[0] not in warned:
                warned.add(w.split(":")[0])
                out(f"warning: {w}")
        results.append(result)
        if result.emitted:
            out(f"frame {frame:g}: {result.visible} billboards from {result.textures} textures "
                f"({result.culled} culled, {result.inside} with the camera inside), {result.seconds:.2f} s "
                f"-> {result.layer}")
        else:
            out(f"frame {frame:g}: up to date -> {result.layer}")
    clips = stitch(emit_dir, stem, [r.layer for r in results])
    out(f"clips: {clips}")
    return results, clips
