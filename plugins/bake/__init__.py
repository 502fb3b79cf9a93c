"""The bake stage (paper 3.1): fixed-direction textures and a shadow texture.

For one tree prototype and the directions its demand asks for, render
orthographic views of the isolated tree in its own frame with the reference
renderer's kernels and light: colour (premultiplied radiance), opacity O_p and
depth at half of the final opacity, one square tile per direction, into one EXR
atlas; and the tree's opacity seen from the sun into a shadow EXR; then the
bake layer with SylvaBakeCacheAPI. A bake whose content hash matches does
nothing.

========  ===========================================================
task      one prototype's demand (sylva.method.demand.PrototypeDemand)
context   BakeContext: the scene, grid, folders, settings, force
returns   BakeResult: paths, whether it baked, why, seconds, tiles
========  ===========================================================

Tile basis for the node at azimuth a, elevation e (own frame): back
v = (cos e cos a, cos e sin a, sin e), right (-sin a, cos a, 0), up v x right;
the tile spans the bounding sphere's diameter, centred on it; Z is the signed
distance from the plane through the sphere's centre (positive away from the viewer).

The method in the project's words: docs/method.md, section 2.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import bakecache, imageio
from sylva.method.demand import Grid, PrototypeDemand, texels_per_voxel
from sylva.render import volume
from sylva.scene import records


# The volume delegate's settings for the baked views: the sun and the dome from the
# per-voxel lattice (sun_shadows, sky_shadows grid), made once a tree and read by every
# view, where the volume's default (hybrid) traces a shadow ray from each sample a view
# sees lit, at step 1. On the sample forest's shot (frames 1:120, 1280x720) the hybrid
# sun at step 0.5 (the bake until 2026-12-24) baked in 132 s, the grid sun at step 1 in 50 s, at the same
# impostor FLIP against the reference (0.0694 and 0.0694; benchmarks/bake_light.py).
SETTINGS = {"step": 1.0, "light_step": 0.0, "sun_shadows": "grid", "sky_shadows": "grid"}


@dataclass
class BakeContext:
    scene: records.Scene
    grid: Grid
    bake_dir: Path
    settings: dict = field(default_factory=lambda: dict(SETTINGS))
    supersample: float = 2.0
    max_resolution: int = 256
    force: bool = False


@dataclass
class BakeResult:
    asset: str
    paths: bakecache.BakePaths
    baked: bool
    reason: str
    seconds: float = 0.0
    tiles: int = 0
    resolution: int = 0
    atlas_bytes: int = 0
    suns: int = 0              # other DistantLight directions baked, an atlas each


def tile_basis(az_deg: float, el_deg: float) -> np.ndarray:
    """3x3 columns right, up, back of the fixed direction (a, e)."""
    a, e = math.radians(az_deg), math.radians(el_deg)
    back = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    right = np.array([-math.sin(a), math.cos(a), 0.0])
    up = np.cross(back, right)
    return np.stack([right, up, back], axis=1)


def sun_basis(to_sun: np.ndarray) -> np.ndarray:
    back = np.asarray(to_sun, np.float64) / np.linalg.norm(to_sun)
    ref = np.array([0.0, 0.0, 1.0]) if abs(back[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    right = np.cross(ref, back)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back], axis=1)


def _frame(basis: np.ndarray, centre: np.ndarray, distance: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = basis
    m[:3, 3] = centre + basis[:, 2] * distance
    return m


def isolated_scene(scene: records.Scene, p: int, sun_local: np.ndarray) -> records.Scene:
    """The prototype alone at the origin of its own frame, lit by the sun in
    that frame, standing on level ground: a plane at its local z = 0 (or at its
    lowest voxel, if lower) hides the lower half of the dome from its voxels as
    the forest's ground does. The plane is not drawn into the textures."""
    g = scene.prototypes[p]
    _, radius = g.bounding_sphere
    z = min(0.0, float(g.local_box[0][2]))
    h = 1e6                    # level ground to the horizon, as far as the dome can tell
    quad = np.array([[[-h, -h, z], [h, -h, z], [h, h, z]], [[-h, -h, z], [h, h, z], [-h, h, z]]], np.float64)
    ground = records.Mesh(path="/bake/ground", triangles=quad, color=np.zeros(3))
    return records.Scene(
        time=scene.time, camera=scene.camera, sun=records.Sun(np.asarray(sun_local, np.float64), scene.sun.irradiance),
        sky=scene.sky, dome=local_dome(scene, p), meshes=(ground,), prototypes=(g,),
        instances=records.Instances(np.zeros(1, np.int32), np.eye(4)[None], (g.prim,)))


def local_dome(scene: records.Scene, p: int):
    """A textured dome turned into prototype p's own frame, as its first
    instance sees it (instances turned otherwise see it turned with them, as
    they see the sun at its mean local direction); None without a texture."""
    dome = scene.dome
    if dome is None:
        return None
    first = np.flatnonzero(np.asarray(scene.instances.prototype) == p)
    m = np.asarray(scene.instances.to_world[first[0]], np.float64)[:3, :3] if len(first) else np.eye(3)
    u, _, vt = np.linalg.svd(m)
    frame = np.ascontiguousarray(np.asarray(dome.frame, np.float64) @ (u @ vt))
    key = hashlib.sha256((dome.key + repr(np.round(frame, 12).tolist())).encode()).hexdigest()
    return records.Dome(dome.texture, frame, key)


def resolution_for(context: BakeContext, demand: PrototypeDemand) -> int:
    """The tile size of a tree's bake: its demand's finest texel, supersampled,
    no finer than texelsPerVoxel texels a voxel of its grid across."""
    grids = context.scene.prototypes[demand.prototype]
    _, radius = grids.bounding_sphere
    min_texel = min(grids.spacing) / texels_per_voxel(context.scene.forest) * context.supersample
    return demand.resolution(radius, context.supersample, hi=context.max_resolution, min_texel=min_texel)


def bake_inputs(context: BakeContext, demand: PrototypeDemand, nodes=None, res=None):
    """(paths, per-input hashes, content hash, resolution, sun in own frame);
    nodes, res: the views and tile size, if not the demand's."""
    grids = context.scene.prototypes[demand.prototype]
    res = resolution_for(context, demand) if res is None else int(res)
    sun_local = demand.sun_local if demand.sun_local is not None else context.scene.sun.direction
    dome = local_dome(context.scene, demand.prototype)
    hashes = bakecache.input_hashes(grids, sun_local, context.scene.sun.irradiance, context.scene.sky,
                                    context.grid, demand.nodes if nodes is None else nodes, res, context.settings,
                                    _variants(demand, sun_local), dome.key if dome is not None else "",
                                    other_suns(context, demand))
    paths = bakecache.BakePaths(Path(context.bake_dir) / demand.asset, demand.asset)
    return paths, hashes, bakecache.content_hash(hashes), res, sun_local


def other_suns(context: BakeContext, demand: PrototypeDemand) -> list:
    """(direction in the own frame, irradiance) of each other DistantLight
    direction (scene.other_suns), each baked alone into an atlas of its own."""
    locals_ = demand.other_sun_locals or [np.asarray(s.direction, np.float64) for s in context.scene.other_suns]
    return [(np.asarray(d, np.float64), np.asarray(s.irradiance, np.float64))
            for d, s in zip(locals_, context.scene.other_suns)]


def sun_pass_scene(scene: records.Scene, direction, irradiance) -> records.Scene:
    """An isolated scene lit by one other DistantLight alone: no dome, no sky
    (its light pass adds to the key sun's and the dome's)."""
    return dataclasses.replace(scene, sun=records.Sun(np.asarray(direction, np.float64),
                                                      np.asarray(irradiance, np.float64)),
                               sky=np.zeros(3), dome=None)


def covering(context: BakeContext, task: PrototypeDemand, paths) -> tuple[int, int] | None:
    """A trusted bake on disk made from the same inputs but for more: every
    view the task asks for and more, at its tile size or finer (a bake for
    the impostor method serves the auto method's smaller demand, and the
    delegate draws from whatever views are baked). (views, tile size) of it,
    or None."""
    record = bakecache.read_layer(paths)
    if record is None:
        return None
    attrs = record["attrs"]
    try:
        cells = {(int(c[0]), int(c[1])) for c in (attrs.get("sylva:bake:cells") or [])}
        held_res = int(attrs.get("sylva:bake:resolution") or 0)
    except (TypeError, ValueError):
        return None
    if not set(task.nodes) <= cells or held_res < resolution_for(context, task):
        return None
    _, _, digest, _, _ = bake_inputs(context, task, nodes=cells, res=held_res)
    return (len(cells), held_res) if bakecache.trusted(paths, digest)[0] else None


def run(context: BakeContext, task: PrototypeDemand) -> BakeResult:
    """Bake one prototype unless a trusted bake of the same inputs exists, or
    one that holds more (covering)."""
    paths, hashes, digest, res, sun_local = bake_inputs(context, task)
    ok, why = bakecache.trusted(paths, digest)
    if ok and not context.force:
        return BakeResult(task.asset, paths, False, "up to date", resolution=res, tiles=len(task.nodes),
                          atlas_bytes=paths.atlas.stat().st_size)
    wider = None if ok or context.force else covering(context, task, paths)
    if wider is not None:
        return BakeResult(task.asset, paths, False, f"up to date (its {wider[0]} views at {wider[1]}^2 hold the "
                                                    f"{len(task.nodes)} asked for)",
                          resolution=wider[1], tiles=wider[0], atlas_bytes=paths.atlas.stat().st_size)
    reason = "forced" if ok else why
    t0 = time.perf_counter()
    paths.folder.mkdir(parents=True, exist_ok=True)
    grids = context.scene.prototypes[task.prototype]
    scene = isolated_scene(context.scene, task.prototype, sun_local)
    # the voxels' light alone: no surface sky map of the bake's ground plane, which
    # no tile draws (render_orthographic meets the trees only)
    tree_only = np.ones(1, np.bool_)
    forest = volume.prepare(scene, context.settings, only=tree_only)
    centre, radius = grids.bounding_sphere
    distance = radius + 2.0 * max(grids.spacing)
    window = 2.0 * radius
    nodes = sorted(task.nodes, key=lambda ij: (ij[1], ij[0]))
    cols = max(1, math.ceil(math.sqrt(len(nodes))))
    rows = max(1, math.ceil(len(nodes) / cols))
    atlas = {"color": np.zeros((rows * res, cols * res, 3), np.float32),
             "alpha": np.zeros((rows * res, cols * res), np.float32),
             "depth": np.zeros((rows * res, cols * res), np.float32),
             "sky": np.zeros((rows * res, cols * res, 3), np.float32)}
    # with each view, the same tree lit by the dome alone, summed by the same march: the
    # colour's dome share, which the blend mode dims by the other trees' cover of the sky
    views = list(_view_slots(context, nodes, cols, res, centre, distance))
    for to_world, at in views:
        tile = volume.render_orthographic(scene, forest, to_world, window, res, context.settings, depth_origin=distance,
                                          dome_share=scene.has_dome)
        tile["sky"] = tile.pop("dome") if scene.has_dome else np.zeros((res, res, 3), np.float32)
        for key in atlas:
            atlas[key][at] = tile[key]
    meta = {"formatVersion": bakecache.FORMAT_VERSION, "contentHash": digest, "asset": task.asset,
            **context.grid.header(),
            "cells": bakecache.header_json([list(n) for n in nodes]), "columns": cols,
            "resolution": res, "window": window, "centre": bakecache.header_json(centre.tolist()),
            "texelSize": window / res, "sunDirection": bakecache.header_json(np.asarray(sun_local).tolist())}
    # colour and opacity in half floats, as the emit's per-frame atlases hold
    # them; depth in float (the warp moves texels by it)
    imageio.write_exr(paths.atlas, atlas, ("color", "alpha", "depth", "sky"), meta, half=True, float_channels=("Z",))
    _keep_levels(paths.atlas, atlas, nodes, views, digest)
    # each other DistantLight direction: the same views lit by it alone (its light made
    # for it), an atlas of the same layout whose dome share is 0
    suns = other_suns(context, task)
    for k, (direction, irradiance) in enumerate(suns):
        lit = sun_pass_scene(scene, direction, irradiance)
        lit_forest = volume.prepare(lit, context.settings, only=tree_only)
        colour = np.zeros_like(atlas["color"])
        for to_world, at in views:
            colour[at] = volume.render_orthographic(lit, lit_forest, to_world, window, res, context.settings,
                                                    depth_origin=distance)["color"]
        lit_atlas = {**atlas, "color": colour, "sky": np.zeros_like(colour)}
        imageio.write_exr(paths.sun_atlas(k + 1), lit_atlas, ("color", "alpha", "depth", "sky"),
                          {**meta, "sunDirection": bakecache.header_json(np.asarray(direction).tolist())},
                          half=True, float_channels=("Z",))
        _keep_levels(paths.sun_atlas(k + 1), lit_atlas, nodes, views, digest)
    # one shadow tile per distinct own-frame sun of the instances: the card's
    # silhouette is geometry, so it is made for each instance's sun exactly
    variants = _variants(task, sun_local)
    s_cols = max(1, math.ceil(math.sqrt(len(variants))))
    s_rows = math.ceil(len(variants) / s_cols)
    shadow = np.zeros((s_rows * res, s_cols * res), np.float32)
    for k, v in enumerate(variants):
        tile = volume.render_orthographic(scene, forest, _frame(sun_basis(v), centre, distance), window, res,
                                          context.settings, depth_origin=distance)
        r, c = divmod(k, s_cols)
        shadow[r * res:(r + 1) * res, c * res:(c + 1) * res] = tile["alpha"]
    imageio.write_exr(paths.shadow, {"alpha": shadow}, ("alpha",), {
        **meta, "cells": "[]", "columns": s_cols,
        "suns": bakecache.header_json([list(map(float, v)) for v in variants]),
        "bases": bakecache.header_json([sun_basis(v).T.tolist() for v in variants])}, half=True)
    zenith = np.array([0.0, 0.0, 1.0])
    sky = volume.render_orthographic(scene, forest, _frame(sun_basis(zenith), centre, distance),
                                     window, res, context.settings, depth_origin=distance)
    imageio.write_exr(paths.sky, sky, ("alpha",), {**meta, "cells": "[]", "basis": bakecache.header_json(
        sun_basis(zenith).T.tolist())}, half=True)
    from pxr import Gf, Sdf, Vt

    values = {
        "sylva:bake:atlas": Sdf.AssetPath(f"./{paths.atlas.name}"),
        "sylva:bake:shadow": Sdf.AssetPath(f"./{paths.shadow.name}"),
        "sylva:bake:skyShadow": Sdf.AssetPath(f"./{paths.sky.name}"),
        "sylva:bake:layout": context.grid.layout,
        "sylva:bake:octahedralSize": int(context.grid.octa_size),
        "sylva:bake:azimuthStep": float(context.grid.az_step),
        "sylva:bake:elevationStep": float(context.grid.el_step),
        "sylva:bake:azimuthRange": Gf.Vec2f(0.0, 360.0),
        "sylva:bake:elevationRange": Gf.Vec2f(*_el_range(context.grid, nodes)),
        "sylva:bake:cells": Vt.Vec2iArray([Gf.Vec2i(int(i), int(j)) for i, j in nodes]),
        "sylva:bake:resolution": int(res),
        "sylva:bake:texelSize": float(window / res),
        "sylva:bake:sunDirection": Gf.Vec3f(*map(float, sun_local)),
        "sylva:bake:sunAtlases": Sdf.AssetPathArray([Sdf.AssetPath(f"./{paths.sun_atlas(k + 1).name}")
                                                     for k in range(len(suns))]),
        "sylva:bake:sunDirections": Vt.Vec3fArray([Gf.Vec3f(*map(float, d)) for d, _ in suns]),
        "sylva:bake:gamma": float(grids.gamma),
        "sylva:bake:formatVersion": bakecache.FORMAT_VERSION,
        "sylva:bake:contentHash": digest,
        "sylva:bake:inputNames": Vt.StringArray(sorted(hashes)),
        "sylva:bake:inputHashes": Vt.StringArray([hashes[k] for k in sorted(hashes)]),
    }
    data = {"atlasSha256": bakecache.sha256_file(paths.atlas), "shadowSha256": bakecache.sha256_file(paths.shadow),
            "skySha256": bakecache.sha256_file(paths.sky),
            "sunAtlasSha256": Vt.StringArray([bakecache.sha256_file(paths.sun_atlas(k + 1)) for k in range(len(suns))]),
            "sylva:source": ", ".join(dict.fromkeys(grids.source))}
    bakecache.write_layer(paths, values, data)
    bakecache.prune_sun_atlases(paths, len(suns))
    return BakeResult(task.asset, paths, True, reason, time.perf_counter() - t0, len(nodes), res,
                      paths.atlas.stat().st_size + sum(paths.sun_atlas(k + 1).stat().st_size for k in range(len(suns))),
                      len(suns))


def check_published(context: BakeContext, task: PrototypeDemand) -> BakeResult:
    """A bake in a folder this process cannot write (a published, read-only
    bake): used when current, else an InputError saying so."""
    paths, _, digest, res, _ = bake_inputs(context, task)
    ok, why = bakecache.trusted(paths, digest)
    wider = None if ok else covering(context, task, paths)
    if wider is not None and not context.force:
        return BakeResult(task.asset, paths, False, "up to date (read-only, holds what is asked)", resolution=wider[1],
                          tiles=wider[0], atlas_bytes=paths.atlas.stat().st_size)
    if not ok:
        raise InputError(f"{paths.folder}: read-only, and its bake of {task.asset} is stale ({why}); "
                         "bake into a writable --bake-dir")
    if context.force:
        raise InputError(f"{paths.folder}: read-only: --force cannot re-bake {task.asset} there")
    return BakeResult(task.asset, paths, False, "up to date (read-only)", resolution=res, tiles=len(task.nodes),
                      atlas_bytes=paths.atlas.stat().st_size)


def _keep_levels(path, atlas: dict, nodes, views, digest: str) -> None:
    """The blend mode's levels of an atlas just written (viewblend.make_levels),
    from its arrays in memory: every render process maps them, none decodes
    the atlas. Written before the bake layer, so a bake killed before its layer
    is re-made whole."""
    from sylva.method import viewblend

    def tiles():
        for node, (_, at) in zip(nodes, views):
            yield node, np.concatenate([atlas["color"][at], atlas["alpha"][at][..., None],
                                        atlas["depth"][at][..., None], atlas["sky"][at]], axis=2)

    viewblend.make_levels(path, tiles(), digest)


def _view_slots(context: BakeContext, nodes, cols: int, res: int, centre, distance: float):
    """Per baked view, in atlas order: its camera (to-world) and its tile's place
    in the atlas (row and column slices)."""
    for k, (i, j) in enumerate(nodes):
        az, el = context.grid.node_direction(i, j)
        r, c = divmod(k, cols)
        yield _frame(tile_basis(az, el), centre, distance), (slice(r * res, (r + 1) * res), slice(c * res, (c + 1) * res))


def _variants(demand: PrototypeDemand, sun_local) -> list:
    return [np.asarray(v, np.float64) for v in (demand.sun_variants or [sun_local])]


def _el_range(grid: Grid, nodes) -> tuple[float, float]:
    if not nodes:
        return (0.0, 0.0)
    els = [grid.node_direction(i, j)[1] for i, j in nodes]
    return (min(els), max(els))
