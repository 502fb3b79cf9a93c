"""`sylva bake`: bake every tree prototype a shot's camera path can see.

    sylva bake STAGE [--frames SPEC] [--explain] [--force] [--asset NAME ...]
                     [--bake-dir DIR] [--azimuth-step DEG] [--elevation-step DEG]

Outputs go under the bake folder (default: bake/ beside the stage):
<asset>/<asset>.atlas.exr, <asset>.shadow.exr, <asset>.bake.usda, and
<stage>.bake.usda, a layer that references each bake layer at its prototype
(sublayer it in the shot, or let `sylva render` do it). Idempotent: a bake
whose content hash matches is left alone. Safe as concurrent farm tasks, one
per asset (--asset): a lock per asset serialises bakes of the same asset.
"""
from __future__ import annotations

import errno
import fcntl
import math
import os
from contextlib import contextmanager
from pathlib import Path

from sylva import registry
from sylva.errors import InputError
from sylva.io import files, framespec
from sylva.method import demand as demand_mod
from sylva.scene import scene_index
from sylva.tools import checks


@contextmanager
def _asset_lock(folder: Path, asset: str):
    """Hold the asset's bake lock; yields False (no lock) when the folder is
    read-only, a published bake: it may then be read, not written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / f".{asset}.lock", os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as exc:
        if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            yield False
            return
        raise InputError(f"{folder}: cannot use the bake folder: {exc.strerror}") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield True
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def frames_of(stage, spec: str | None) -> list[float]:
    if spec:
        return framespec.parse_frames(spec)
    if stage.HasAuthoredTimeCodeRange():
        return framespec.parse_frames(f"{stage.GetStartTimeCode():g}:{stage.GetEndTimeCode():g}")
    return [1.0]


def default_bake_dir(stage_path) -> Path:
    return Path(stage_path).resolve().parent / "bake"


def overlay_path(stage_path, bake_dir: Path) -> Path:
    return Path(bake_dir) / f"{Path(stage_path).stem}.bake.usda"


def analyse(stage, frames, *, camera=None, resolution=None, settings=None, az_step=None, el_step=None,
            layout=None, octa_size=None, method=None, error_budget=None, every_view=False):
    """(first-frame scene, grid, demands) for a frame range. layout,
    octa_size: the bake's direction grid (None: the forest's bakeLayout and
    octahedralSize). method: the method the bake is for (None: the forest's);
    for one that follows an error budget (auto) only what its impostors can
    ask for at that budget (auto_budget_of; method/auto.plan), else, or with
    every_view, every tree in view."""
    scene = scene_index.read_scene(stage, frames[0], camera=camera, resolution=resolution, settings=settings)
    def given(option, name, fallback):       # an authored 0 is checked as 0, never taken for "unset"
        if option is not None:
            return option
        value = scene.forest.get(name)
        return fallback if value is None else value

    grid = demand_mod.Grid(float(given(az_step, "azimuthStep", 30.0)), float(given(el_step, "elevationStep", 30.0)),
                           str(given(layout, "bakeLayout", "azel")), given(octa_size, "octahedralSize", 9)).check()
    times = scene_index.camera_sample_times(stage, frames, camera, settings)
    cameras = scene_index.read_cameras(stage, times, camera=camera, resolution=resolution, settings=settings)
    lod = float(given(None, "lodTarget", 1.0))
    if not (math.isfinite(lod) and lod > 0):
        raise InputError(f"sylva:forest:lodTarget {lod:g}: texels per screen pixel, positive and finite")
    demand_mod.texels_per_voxel(scene.forest)         # checked before any work
    # a forest whose trees move (an animated instancer, swaying or scrolling trees)
    # asks for the directions of every frame's instances, not only the first's
    moving = scene_index.time_varying_prims(stage) - _camera_prims(stage, scene.camera.path)
    instances = [scene_index.read_instances(stage, t, scene.prototypes) for t in times] if moving else None
    steps, budget = None, None if every_view else auto_budget_of(stage, scene, method, error_budget)
    if budget is not None:
        from sylva.method import auto

        steps = auto.plan(scene, cameras, budget, auto.ErrorModel.load(), grid, instances)
    demands = demand_mod.analyse(scene, cameras, grid, lod_target=lod, instances=instances, impostor_steps=steps)
    return scene, grid, demands


def auto_budget_of(stage, scene, method: str | None, error_budget) -> float | None:
    """The error budget a bake follows: for a delegate whose settings take one
    (its `--error-budget` setting: the auto method's; method, else the
    forest's sylva:forest:method) --error-budget, else the forest's
    errorBudget; None for any other (the bake holds every view in sight)."""
    delegate = registry.delegate(method or scene_index.forest_method(stage))
    setting = delegate.settings.option_of("--error-budget")
    if setting is None:
        if error_budget is not None:
            raise InputError(f"--error-budget {error_budget}: not an option of the {delegate.name} method")
        return None
    value = error_budget if error_budget is not None else scene.forest.get(setting.schema.rsplit(":", 1)[-1])
    if value is None:
        return delegate.settings.resolve()[setting.name]
    return setting.value(value, "--error-budget" if error_budget is not None else setting.schema)


def asset_keys(stage, frames, *, bake_dir, camera=None, resolution=None, settings=None, method=None,
               error_budget=None) -> dict[str, str]:
    """Per tree asset the frames need, the content hash of its bake: everything
    the bake depends on (its field, the grid, the resolution it is baked at,
    the sun, the pixel sources), as `bake` computes it. Equal hashes, equal
    bakes: a farm keys its bake tasks by them."""
    scene, grid, demands = analyse(stage, frames, camera=camera, resolution=resolution, settings=settings,
                                   method=method, error_budget=error_budget)
    plugin = registry.load("bake", "stage")
    context = plugin.BakeContext(scene=scene, grid=grid, bake_dir=Path(bake_dir), force=False, max_resolution=256)
    return {d.asset: plugin.bake_inputs(context, d)[2] for d in sorted(demands, key=lambda d: d.asset)}


def _camera_prims(stage, camera_path: str) -> set[str]:
    """The camera prim and its ancestors: what moves the camera, not the trees."""
    out, prim = set(), stage.GetPrimAtPath(camera_path)
    while prim and not prim.IsPseudoRoot():
        out.add(str(prim.GetPath()))
        prim = prim.GetParent()
    return out


def bake(stage_path, frames_spec=None, *, assets=None, bake_dir=None, force=False, explain=False,
         camera=None, resolution=None, settings=None, az_step=None, el_step=None, max_resolution=256,
         out=print, stage=None, layout=None, octa_size=None, method=None, error_budget=None, every_view=False):
    """Bake (or explain) the stage's prototypes; returns the bake results.
    Every input is checked before anything is written. stage: the stage of
    stage_path already open (a render job's), read instead of opening it again.
    method, error_budget, every_view: what the bake is for (analyse)."""
    checks.folder(bake_dir, "--bake-dir")
    if not (isinstance(max_resolution, int) and 8 <= max_resolution <= 8192):
        raise InputError(f"--max-resolution {max_resolution}: a tile size from 8 to 8192 texels")
    checks.resolution(resolution)
    stage = stage if stage is not None else scene_index.open_stage(stage_path)
    frames = frames_of(stage, frames_spec)
    scene, grid, demands = analyse(stage, frames, camera=camera, resolution=resolution,
                                          settings=settings, az_step=az_step, el_step=el_step, layout=layout,
                                          octa_size=octa_size, method=method, error_budget=error_budget,
                                          every_view=every_view)
    known = [d.asset for d in demands]
    if assets:
        missing = sorted(set(assets) - set(known))
        if missing:
            raise InputError(f"--asset {', '.join(missing)}: not a tree of this stage; known: {', '.join(known)}")
        demands = [d for d in demands if d.asset in assets]
    seen = {}
    for g in scene.prototypes:     # asset names name the bake's folders and files
        files.check_name(g.asset, f"{g.root} assetInfo name")
        if g.asset in seen:
            raise InputError(f"{seen[g.asset].prim} and {g.prim}: two different trees share the asset name "
                             f"{g.asset!r} ({g.root} assetInfo name), so their bakes would share one folder: "
                             "give each tree asset a name of its own")
        seen[g.asset] = g
    plugin = registry.load("bake", "stage")
    bake_dir = Path(bake_dir) if bake_dir else default_bake_dir(stage_path)
    context = plugin.BakeContext(scene=scene, grid=grid, bake_dir=bake_dir, force=force,
                                 max_resolution=int(max_resolution))
    if explain:
        shape = (f"octahedral {grid.octa_size} x {grid.octa_size}" if grid.octahedral
                 else f"{grid.az_step:g} x {grid.el_step:g} degrees")
        out(f"{stage_path}: frames {frames[0]:g}-{frames[-1]:g}, grid {shape}, "
            f"bake folder {bake_dir}")
        out(demand_mod.describe(demands, grid, lambda d: plugin.resolution_for(context, d)))
        return []
    results = []
    for d in demands:
        with _asset_lock(bake_dir / d.asset, d.asset) as writable:
            result = plugin.run(context, d) if writable else plugin.check_published(context, d)
        results.append(result)
        verb = f"baked ({result.reason})" if result.baked else result.reason
        lights = f" (and lit by each of {result.suns} other DistantLight(s) alone)" if result.suns else ""
        out(f"{d.asset}: {verb}: {result.tiles} tiles of {result.resolution}^2{lights}, "
            f"{result.atlas_bytes / 1e6:.2f} MB, {result.seconds:.2f} s -> {result.paths.atlas}")
    from sylva.io import bakecache

    # every prototype of the stage, whichever assets this task baked: concurrent
    # per-asset tasks all write the same overlay
    entries = [(g.root, f"./{g.asset}/{g.asset}.bake.usda") for g in scene.prototypes]
    bakecache.write_overlay(overlay_path(stage_path, bake_dir), entries)
    return results
