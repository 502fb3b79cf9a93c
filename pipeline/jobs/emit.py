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

import os
from pathlib import Path

from sylva import registry
from sylva.errors import InputError
from sylva.jobs import bake as bake_mod
from sylva.method import viewtex
from sylva.scene import scene_index
from sylva.tools import checks


def default_emit_dir(stage_path) -> Path:
    return Path(stage_path).resolve().parent / "emit"


def open_with_bake(stage_path, bake_dir: Path, stage=None):
    """The stage with the bake overlay in its session layer; InputError if unbaked.
    stage: the stage of stage_path already open (a render job's), given the
    overlay instead of a second stage being opened."""
    overlay = bake_mod.overlay_path(stage_path, bake_dir)
    if not overlay.is_file():
        raise InputError(f"{stage_path}: no bake in {bake_dir} (run `sylva bake {stage_path}` first)")
    stage = stage if stage is not None else scene_index.open_stage(stage_path)
    if str(overlay) not in stage.GetSessionLayer().subLayerPaths:
        stage.GetSessionLayer().subLayerPaths.append(str(overlay))
    return stage


class BrokenBake(InputError):
    """A bake whose records and hashes say it is current, but whose files do
    not decode: made again by the render job that meets it (render_frames)."""

    def __init__(self, message: str, asset: str, paths, why: str):
        super().__init__(message)
        self.asset, self.paths, self.why = asset, paths, why


def load_bakes(scene, cache: dict, each_tile=None) -> dict:
    """BakedTree per asset of the scene, from the bake records; errors name the asset.

    A bake is checked (format, inputs, file hashes) when it is read into the
    cache; later frames use what was read and checked. Bakes are read on every
    core (OpenImageIO and hashlib release the GIL). each_tile: see
    viewtex.load_bake (what is kept of each tile, made as it is read)."""
    from concurrent.futures import ThreadPoolExecutor

    from sylva.io.bakecache import BakePaths, sha256_file, trusted
    from sylva.method import viewblend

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
        try:
            def one(atlas):
                if each_tile is viewblend.tile_levels:      # the blend mode: its levels mapped from beside the atlas
                    return viewblend.load_levels(atlas, paths.shadow, paths.sky, sha256_file(atlas))
                return viewtex.load_bake(atlas, paths.shadow, paths.sky, each_tile=each_tile)

            tree = one(paths.atlas)
            # the tree lit by each other DistantLight alone: the impostors' light passes
            tree.suns = tuple(one(paths.sun_atlas(k + 1)) for k in range(len(g.bake.get("sunAtlases") or ())))
            return tree
        except (InputError, OSError, ValueError, KeyError, TypeError, RuntimeError) as exc:
            why = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
            raise BrokenBake(f"{g.root}: the bake of {g.asset!r} does not decode ({why}); run `sylva bake "
                             f"--force --asset {g.asset}`", g.asset, paths, why) from exc

    if todo:
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            jobs = {key: pool.submit(load, *job) for key, job in todo.items()}
        for key in todo:            # in the scene's order: the first bad bake is the one named
            cache[key] = jobs[key].result()
    return {g.asset: cache[(g.asset, g.bake["contentHash"])] for g in scene.prototypes}


def emit(stage_path, frames_spec=None, *, bake_dir=None, emit_dir=None, camera=None, resolution=None,
         settings=None, out=print, bake_cache=None, lod_target=None, synthesis=None, stage=None):
    """Emit the frames of frames_spec; returns (frame results, the clips layer).

    stage: the stage already open with this bake's overlay (open_with_bake),
    to be read instead of opening it again (a render of many frames keeps one);
    synthesis: how view textures are made (viewtex.Synthesis, checked here;
    None: the paper's splat)."""
    synthesis = viewtex.Synthesis() if synthesis is None else synthesis.check()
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
        context = plugin.EmitContext(scene=scene, bakes=load_bakes(scene, cache), emit_dir=emit_dir, stem=stem,
                                     synthesis=synthesis, lod_target=lod_target)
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
    clips = plugin.stitch(emit_dir, stem, [r.layer for r in results], plugin.topology_key(scene))
    out(f"clips: {clips}")
    return results, clips
