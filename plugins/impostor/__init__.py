"""The impostor render delegate (`--method impostor`, the default), paper 3.3.

Camera rays meet the frame's billboards (a BVH over their boxes: the cost grows
with the pixels and the trees a ray can meet, not with the forest) and the
stage's meshes. Every billboard texel a ray crosses is placed at its own depth
and all of them are composited front to back, so interpenetrating trees need
no joint bake. Shadow rays to the sun cross the shadow cards (each attenuates
by its opacity) and meshes, for the ground and for billboard texels (a tree's
own card is skipped: its self-shadow is baked). Surfaces see the sky straight
up through the trees' sky cards (horizontal, the tree's opacity from above).
The cards face fixed lights, so both are looked up in deep shadow maps
(kernels/shadowmap.py), built once per set of cards and reused by every frame,
instead of walking the cards per ray. Same camera, sun, ground and colour pipeline as the volume
delegate, so the two images compare pixel for pixel. Each other DistantLight
direction is a light pass of its own (scene.sun_passes: the trees as baked in
that light alone, cards facing it), added to the key sun's and the dome's.

Two modes (`sylva:forest:impostorMode`, `sylva render --impostor-mode`):
`paper` renders the frame's billboards with their view textures (the emit's
per-frame synthesis, paper 3.2); `blend` makes each ray's own view of every
tree it meets from the baked tiles (kernels/blend.py): no per-frame textures.

Its settings are SETTINGS below, each with its default, domain and meaning
(`sylva plugins impostor` prints them). `open(job)` is the render job's
session over a shot (shot.Shot: the bake, then every frame in memory).

`cache` (a sylva.cache.Cache the caller keeps for a shot, shot.py) holds
what frames share: the cards' deep shadow maps, texture files read (a budget
of imageio.TextureCache.BUDGET), the blend mode's packed tiles, the ground's
sky maps and the near trees' volume light, under the render's memory budget.
Without one a frame builds all of it for itself: nothing is kept between calls.

Example::

    scene = scene_index.read_scene(stage_with_emit_layers, 1)
    aovs = registry.load("impostor", "delegate").render(scene, {"mode": "paper"})

The method in the project's words: docs/method.md, sections 3 and 5.
"""
from __future__ import annotations

import builtins
import hashlib
import math
import os
import time
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from sylva import delegate
from sylva.errors import InputError
from sylva.io import files, imageio
from sylva.kernels import bvh, shadowmap
from sylva.kernels import dome as dome_kernels
from sylva.kernels.camera import Film, camera_of
from sylva.kernels.impostor import Ground, Quads, Textures, render_impostors
from sylva.method import packing
from sylva.scene import local_lights


def _pack_quads(quads, tex_index, with_tree=True):
    """Arrays of the quads and (with_tree) a BVH over their boxes; an empty set
    packs to empty arrays."""
    n = len(quads)
    if not n:
        empty = (np.zeros((0, 3)),) * 4 + (np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64))
        tree = bvh.build(np.full((1, 3), 1e30), np.full((1, 3), 1e30)) if with_tree else None
        return empty, np.zeros(0), tree
    f = lambda attr: np.array([getattr(q, attr) for q in quads], np.float64).reshape(n, -1)  # noqa: E731
    centre, right, up = f("centre"), f("right"), f("up")
    tree = None
    if with_tree:
        corners = [centre + sx * right + sy * up for sx in (-1, 1) for sy in (-1, 1)]
        pad = 1e-4
        tree = bvh.build(np.minimum.reduce(corners) - pad, np.maximum.reduce(corners) + pad)
    arrays = (centre, right, up, f("normal"), f("uv_rect"),
              np.array([tex_index[q.texture] for q in quads], np.int64),
              np.array([q.instance for q in quads], np.int64))
    return arrays, np.array([q.depth_scale for q in quads], np.float64), tree


MAP_TEXELS = 8 * 2 ** 20    # a deep shadow map's grid is at most this many texels


def _map_texel(cards, tex_w) -> float:
    """Light-space texel of a deep shadow map: half the finest card texel (card
    width over its texels across), so the map resolves what the card textures
    hold; coarser when the cards' footprint would need more than MAP_TEXELS."""
    centre, right, up, _, rect, tex_id, _ = cards
    if not len(centre):
        return 1.0
    widths = 2 * np.linalg.norm(right, axis=1)
    texels = np.maximum((rect[:, 2] - rect[:, 0]) * tex_w[tex_id], 1.0)
    texel = 0.5 * float(np.min(widths / texels))
    corners = np.concatenate([centre + sa * right + sb * up for sa in (-1, 1) for sb in (-1, 1)])
    extent = float(np.ptp(corners, axis=0).max())       # bounds the footprint in any light space
    return max(texel, extent / math.sqrt(MAP_TEXELS))


def _shadow_map(direction, cards, card_textures, tex_args, cache):
    """The cards' deep shadow map, kept in the caller's cache by everything it
    depends on (cards, their textures, the direction); a texture file is known
    as written (path, mtime, size), a texture in memory by its name."""
    h = hashlib.sha256(np.asarray(direction, np.float64).tobytes())
    for a in cards[:5] + cards[6:]:
        h.update(np.ascontiguousarray(a).tobytes())
    for p in sorted(set(card_textures)):       # each card's texture: its index, hashed with the cards
        h.update(repr(imageio.texture_key(p) if os.path.isfile(p) else p).encode())
    key = h.hexdigest()
    maps = cache.get("shadow-map", key)
    if maps is None:        # the last few are kept (animated cards make new ones)
        maps = cache.put("shadow-map", shadowmap.build(direction, *cards, *tex_args, _map_texel(cards, tex_args[2])),
                         key, keep=4)
    return maps


def _near_radii(value, where):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= float(value) < math.inf:
        raise InputError(f"{where}={value!r}: a number of bounding radii, finite and >= 0")
    return float(value)


S = delegate.Setting
MODES = ("paper", "blend")
# the settings both impostor delegates take (auto: all but mode, whose blend it always draws)
COMMON = [
    S("depth_sort", True, "paper: composite texels by their own depth; false sorts whole billboards by quad "
      "distance (plain billboard sorting)"),
    S("iterations", 1, "blend, and paper with warp gather: parallax corrections by the baked depth per view",
      low=0, high=8),
    S("lod", 1.0, "texels per screen pixel", low=0.0, low_open=True, option="--lod-target",
      schema="sylva:forest:lodTarget"),
    S("views", "auto", "blend: the views and weights from each ray's direction (ray), from the tree's direction "
      "to the eye, one set a tree and frame (tree), or per ray only for trees whose angular radius exceeds "
      "ray_cells view-grid cells (auto)", choices=("auto", "ray", "tree")),
    S("ray_cells", 0.5, "blend, views auto: that threshold, in cells of the bake's direction grid (its smaller "
      "step)", low=0.0),
    S("weights", "triangle", "blend: the views around a direction: three, barycentric in the half of the "
      "direction-grid cell (triangle), the cell's four corners, bilinear (bilinear), or its one corner nearest "
      "the direction (nearest: a third of triangle's fetches; the views switch where the directions cross "
      "mid-cell)", choices=("bilinear", "triangle", "nearest")),
    S("start", "nearest", "blend: the views' opacity and depth on their centre planes, where each view's "
      "correction starts, read from the nearest texel (nearest) or bilinear (bilinear)",
      choices=("nearest", "bilinear")),
    S("warp", "splat", "paper: how the four baked views become the view texture: splat (the paper's forward "
      "warp, holes filled) or gather (per texel a ray met with each view's tile by its depth)",
      choices=("splat", "gather")),
    S("supersample", 0, "paper: texture texels per LOD texel across; 0: the warp's own (2 for splat, 1 for "
      "gather)", low=0, high=4),
    S("view_error", 0.25, "paper: the parallax, in texture texels, a view may be off the texture it shares with "
      "other instances and earlier frames (larger: more reuse, more error and popping)", low=0.0,
      low_open=True, high=64.0),
    S("near", "volume", "blend: a tree around the camera (the eye inside its grid box), which no impostor can "
      "stand for: volume-rendered at `--quality preview` settings (volume) and composited with the texels by "
      "depth, or left out with a note (drop)", choices=("volume", "drop")),
    S("near_radii", 0.0, "blend, near volume: also volume-render the trees whose centre is within this many "
      "bounding radii of the eye", check=_near_radii, takes="a finite number from 0"),
    S("sky_cover", "trees", "blend: the dome's share dimmed by the other trees (kernels/ambient), or not (none)",
      choices=("trees", "none")),
    S("surface_map_pixels", packing.SURFACE_MAP_PIXELS, "the ground's sky map: a far surface reads a coarser "
      "level of it, whose texel spans up to this many of its pixels (each coarse texel the mean over its "
      "area), so a frame makes the texels its pixels need, not the ground's whole area; 0: the finest level "
      "everywhere", low=0.0, high=64.0),
]
SETTINGS = delegate.Settings("impostor", [
    S("mode", "blend", "paper: the frame's billboards with view textures made from the four baked views "
      "(paper 3.2); blend: each ray's own view of every tree it meets, from the baked tiles", choices=MODES,
      option="--impostor-mode", schema="sylva:forest:impostorMode"),
    *COMMON,
    S("resolution_scale", 1.0, "render at this fraction of the camera's width and height, then scale the image "
      "up to them (colour and alpha bilinear, depth nearest), as the volume's setting does: a quarter of the "
      "rays at 0.5, the LOD at the rendered pixels, and the bake `sylva render` makes follows that size",
      low=0.0, low_open=True, high=1.0)])
del S

# `sylva warm`'s renders of this delegate (extra arguments): the bake and the blend kernel, the
# paper mode, deep frames
WARM = (("the bake and the blend impostor", []), ("the paper impostor", ["--impostor-mode", "paper"]),
        ("deep frames", ["--deep"]))

def _texture(scene, name, cache):
    """A texture of the scene: from memory (the shot's records) or read from its file."""
    if name in scene.textures:
        return scene.textures[name]
    files = cache.get("texture-files")
    if files is None:
        files = cache.put("texture-files", imageio.TextureCache())
    return files.get(name)


def _pack_textures(arrays):
    sizes = [t.size for t in arrays]
    tex = np.concatenate([t.ravel() for t in arrays]) if arrays else np.zeros(1, np.float32)
    tex_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if arrays else np.zeros(1, np.int64)
    tex_w = np.array([t.shape[1] for t in arrays] or [1], np.int64)
    tex_h = np.array([t.shape[0] for t in arrays] or [1], np.int64)
    tex_ch = np.array([t.shape[2] for t in arrays] or [1], np.int64)
    return tex, tex_off, tex_w, tex_h, tex_ch


def _card_maps(scene, cache):
    """The sun cards' deep shadow map of the scene. A shot's frames pass the same
    card records and textures (shot.Shot): then the last map is taken as it is,
    without going over the cards again (16,384 trees have 32,768 cards)."""
    sun_t = tuple(np.asarray(scene.sun.direction, np.float64))
    memo = cache.get("card-maps")
    if memo is not None and memo[0] is scene.shadow_cards and memo[1] == sun_t \
            and all(scene.textures.get(p) is a for p, a in memo[2]):
        return memo[3]
    paths = sorted({q.texture for q in scene.shadow_cards})
    tex_args = cache.get("card-textures", tuple(paths))
    if tex_args is None:
        tex_args = cache.put("card-textures", _pack_textures([_texture(scene, p, cache) for p in paths]),
                             tuple(paths), keep=2)
    tex_index = {p: i for i, p in enumerate(paths)}
    sun = np.asarray(scene.sun.direction, np.float64)
    sc = _pack_quads(sun_cards(scene.shadow_cards, sun), tex_index, with_tree=False)[0]   # read through maps
    # the sky cards stay in the emitted layers; the ground's dome comes from _ground_sky
    maps = _shadow_map(sun, sc, [paths[k] for k in sc[5]], tex_args, cache)
    cache.put("card-maps", (scene.shadow_cards, sun_t, tuple((p, scene.textures.get(p)) for p in paths), maps))
    return maps


def sun_cards(cards, sun) -> list:
    """The cards that shadow sun rays: per instance the one facing the sun most
    nearly (its shadow card faces the sun's baked variant; its sky card faces
    the tree's own up, whatever the stage's up axis is)."""
    best = {}
    for q in cards:
        facing = float(q.normal @ sun)
        if q.instance not in best or facing > best[q.instance][0]:
            best[q.instance] = (facing, q)
    return [q for q in cards if best[q.instance][1] is q]


def _forest_of(scene, cache):
    """The scene's trees and meshes packed as the volume kernels take them
    (packing.pack, attach_meshes), once for the shot's frames: they pass the
    same static records (shot.Shot). The ground's sky maps and the trees'
    cover of the sky march it."""
    static = (scene.prototypes, scene.instances, scene.meshes)
    memo = cache.get("forest")
    if memo is None or not all(a is b for a, b in zip(memo[0], static)):
        forest = packing.pack(scene)
        packing.attach_meshes(forest, scene)
        memo = cache.put("forest", (static, forest))
    return memo[1]


def _ground_sky(scene, cache, pixels: float):
    """The surfaces' cosine-weighted dome visibility through the trees, made
    from the volumes as the reference makes it (packing.SkyTiles), so the
    ground under a crown sees the sky through the leaves in every direction,
    not only straight up: per frame the tiles of the map around the points
    the camera's rays hit on the ground (kernels.probe.surface_tiles, the
    kernels' own rays), each tile once per forest and sun, kept beside the
    bakes for the shot's other jobs. (tri_group, groups, values)."""
    # what the map depends on is what the reference's light depends on (the
    # sun direction besides, fixed per shot), keyed the same way
    dome = scene.has_dome
    # hashing the volumes costs ~10 ms: a shot's frames share the same static
    # records (shot.Shot), so the key is kept for as long as they are the same objects
    static = (scene.prototypes, scene.instances, scene.meshes)
    light = (tuple(np.asarray(scene.sun.direction, np.float64)), dome, scene.dome.key if scene.dome else None,
             float(pixels))
    memo = cache.get("ground-sky-key")
    if memo is not None and memo[1] == light and all(a is b for a, b in zip(memo[0], static)):
        key = memo[2]
    else:
        # (maps of one value a texel, or rgb under a textured dome: "surface-rgb" names the layout)
        key = packing.light_key(scene, 1.0, True, ("surface-rgb", dome, packing.SKY_TILE,
                                                   packing.SURFACE_MAP_DIRECTIONS, packing.SURFACE_MAP_STEP,
                                                   *((packing.SKY_MAP_FORM, float(pixels)) if pixels > 0 else ())))
        cache.put("ground-sky-key", (static, light, key))
    made = cache.get("ground-sky", key)
    if made is None:
        cache.drop("ground-sky")            # one forest's map at a time
        forest = _forest_of(scene, cache)
        tiles = None
        if len(forest.tris) and (len(forest.inst_proto) or scene.dome is not None) and dome:
            tiles = packing.SkyTiles(forest, forest.min_spacing, True, packing.SURFACE_MAP_DIRECTIONS,
                                     packing.SURFACE_MAP_STEP * forest.min_spacing,
                                     packing.SKY_REACH * packing.trees_extent(forest), pixels)
            folder = cache.folder           # the shot's bake folder: the map is kept beside the bakes
            kept = _load_maps(folder, "groundsky:" + key) if folder else None
            if kept is not None:
                tiles.merge(kept)
        made = cache.put("ground-sky", (forest, tiles), key)
    forest, tiles = made
    if tiles is None:
        return forest.tri_group, forest.groups, forest.sky_map
    cam = scene.camera
    if tiles.ensure_seen(forest, camera_of(cam, cam.width, cam.height), 1) and cache.folder:
        _save_maps(cache.folder, "groundsky:" + key, tiles.export())
    return tiles.tri_group, tiles.groups, tiles.sky_map


COVER_NODES = (8, 4, 4)     # the cover grid over each tree's box: z, y, x nodes (kernels/ambient)
COVER_DIRECTIONS = 64       # the dome's directions, as the bake's light takes them (its sky_directions)


def _neighbour_sky(scene, cache, drawn, proto_box, on: bool = True):
    """Per instance the other trees' cover of its sky (kernels/ambient): an
    (N, nz, ny, nx) float32 grid over its prototype's density box (proto_box:
    (P, 6) prototype-local lo, hi, as kernels/blend.cover_at reads it), made from
    the volumes for the drawn instances that have none yet and kept for the
    shot's frames (one forest at a time). All ones without a dome (no share to
    scale), with a single tree, or not on (the sky_cover setting "none":
    the dome's share is then drawn as baked, only the sun's part under the
    other trees' cards)."""
    n = len(scene.instances)
    if not scene.has_dome or n < 2 or not on:
        return np.ones((max(n, 1), 1, 1, 1), np.float32)
    static = (scene.prototypes, scene.instances, scene.meshes)
    memo = cache.get("cover")
    dome_key = scene.dome.key if scene.dome is not None else tuple(np.asarray(scene.sky, np.float64))
    if memo is None or memo[1] != dome_key or not all(a is b for a, b in zip(memo[0], static)):
        memo = cache.put("cover", (static, dome_key, np.ones((n,) + COVER_NODES, np.float32), np.zeros(n, np.bool_)))
    _, _, cover, have = memo
    todo = np.flatnonzero(np.asarray(drawn, np.bool_) & ~have)
    if len(todo):
        from sylva.kernels.ambient import neighbour_sky

        forest = _forest_of(scene, cache)
        nz, ny, nx = COVER_NODES
        box = np.asarray(proto_box, np.float64)[forest.inst_proto[todo]]        # (k, 6) local lo, hi
        f = np.stack(np.meshgrid(np.linspace(0, 1, nz), np.linspace(0, 1, ny), np.linspace(0, 1, nx),
                                 indexing="ij"), axis=-1).reshape(-1, 3)[:, ::-1]   # (m, 3) x y z fractions
        local = box[:, None, :3] + f[None] * (box[:, None, 3:] - box[:, None, :3])
        l2w = np.asarray(scene.instances.to_world, np.float64)[todo]
        world = np.einsum("kij,kmj->kmi", l2w[:, :3, :3], local) + l2w[:, None, :3, 3]
        dirs = packing.sphere_directions(COVER_DIRECTIONS)
        weights = np.ones(len(dirs))
        if scene.dome is not None:
            rad = dome_kernels.radiance_at(scene.dome, COVER_DIRECTIONS, dirs)
            weights = rad @ np.array([0.2126, 0.7152, 0.0722])
        out = np.empty(world.shape[0] * world.shape[1])
        neighbour_sky(np.repeat(todo, world.shape[1]).astype(np.int64), np.ascontiguousarray(world.reshape(-1, 3)),
                      np.ascontiguousarray(dirs), np.ascontiguousarray(weights), forest.min_spacing,
                      packing.grids(forest), forest.bvh, forest.tris if forest.tris is not None
                      else np.zeros((0, 3, 3)), out)
        cover[todo] = out.reshape((len(todo),) + COVER_NODES)
        have[todo] = True
    return cover


SKY_MAPS = "groundsky"      # <bake folder>/groundsky/<key>.npz: the tiles of the ground's sky maps a forest's jobs made


def _map_file(folder, key: str) -> Path:
    return Path(folder) / SKY_MAPS / f"{key.split(':', 1)[1]}.npz"


def _load_maps(folder, key: str):
    """The tiles of the ground's sky maps saved under this key by an earlier job
    of the same forest (another chunk of the shot, another worker), or None; a
    file that does not read back whole is left to be made again."""
    path = _map_file(folder, key)
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in ("tiles", "layout", "values", "single")}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def _save_maps(folder, key: str, kept: dict) -> None:
    """Keep the tiles for the shot's next jobs (temporary name, then rename);
    a read-only bake folder (a published bake) just keeps none."""
    path = _map_file(folder, key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with files.replacing(path) as tmp, builtins.open(tmp, "wb") as fh:
            np.savez(fh, **kept)
    except OSError:
        pass


def _shadow_casters(tris):
    """The triangles that can shadow a surface point: none when every mesh lies
    in one plane (a ray leaving a plane cannot meet it again), else all."""
    if not len(tris):
        return tris
    v = tris.reshape(-1, 3)
    n = np.cross(tris[0, 1] - tris[0, 0], tris[0, 2] - tris[0, 0])
    size = float(np.ptp(v, axis=0).max()) or 1.0
    if np.linalg.norm(n) > 0 and np.abs((v - tris[0, 0]) @ (n / np.linalg.norm(n))).max() <= 1e-9 * size:
        return np.zeros((0, 3, 3))
    return tris


def background_kernels(mode: str) -> tuple[str, ...]:
    """The long kernels (tools/warm.KERNELS) a job in impostor mode `mode` will
    call: the render job compiles those the cache lacks in a process of its
    own while it bakes."""
    return ("blend", "bins", "views") if mode == "blend" else ()


def open(job):
    """The render job's session (the delegate contract): the bake, then the shot's frames in memory."""
    from .session import Session

    return Session(job)


def check(job, scene) -> None:
    from .session import check as check_job

    check_job(job, scene)


def shot_tasks(job) -> list:
    from .session import shot_tasks as tasks

    return tasks(job)


def settings_of(settings: dict | None) -> dict:
    """The settings over their defaults, each checked (SETTINGS.check), the
    paper mode's synthesis too."""
    s = SETTINGS.check(settings)
    synthesis(s)
    return s


def synthesis(settings: dict):
    """The paper mode's view-texture synthesis (viewtex.Synthesis) from checked or default settings."""
    from sylva.method.viewtex import Synthesis

    s = {**SETTINGS.defaults, **settings}
    return Synthesis(s["warp"], s["supersample"], s["iterations"], s["view_error"]).check()


def render(scene, settings: dict | None = None, progress=None, cache=None, deep: int = 0,
           auto=None) -> dict:
    """AOVs of one frame: color (H, W, 3) linear, alpha (H, W), depth (H, W); with deep > 0
    also "deep": (count (H, W) int32, samples (N, 6) float32: r g b a z zback, pixel by
    pixel in row order, front to back, at most `deep` a pixel: the texels, then the
    surface or the sky).

    Every DistantLight: the scene's key sun and dome make the first pass; each
    of scene.sun_passes (the scene lit by another DistantLight alone, its
    trees baked in that light, its cards facing it) one more, drawn with the
    same trees, levels and forms; light adds, so their colours sum (as the
    volume delegate's passes do). Suns without a pass are notes.

    auto (blend mode; the auto method, method/auto.Request): per instance and
    frame its form (method/auto.Forms): whether it is drawn, how many mip levels
    coarser than the LOD target asks, or volume-rendered by the reference
    kernel instead, its samples composited with the texels by depth in the same
    pixels, over the same ground; a frame whose budget only the reference meets
    is the reference's (render/volume.render).

    resolution_scale below 1: every pass is rendered for the camera at that
    fraction of its size (its LOD too) and the AOVs scaled up to it
    (render/volume.upscale, as the volume delegate does); no deep frames."""
    from sylva.cache import Cache

    cache = Cache.unbounded() if cache is None else cache
    full = scene.camera
    scale = float(settings_of(settings)["resolution_scale"])
    if scale == 1.0:
        return _render_passes(scene, settings, progress, cache, deep, auto)
    from sylva.render import volume

    if deep:
        raise InputError(f"--deep: a deep pixel holds one camera ray's samples; resolution_scale {scale:g} must be 1")
    W, H = volume.scaled_size(full.width, full.height, scale)
    aovs = _render_passes(replace(scene, camera=replace(full, width=W, height=H)), settings, progress, cache, deep,
                          auto)
    if (W, H) != (full.width, full.height):
        aovs["color"], aovs["alpha"], aovs["depth"] = volume.upscale_aovs(aovs["color"], aovs["alpha"], aovs["depth"],
                                                                         full.height, full.width)
    aovs.setdefault("stats", {})["rendered_size"] = [W, H]
    return aovs


def _render_passes(scene, settings, progress, cache, deep, auto) -> dict:
    """render() at the scene camera's own size: the key pass, then each sun's."""
    passes = tuple(scene.sun_passes)
    if passes and len(passes) != len(scene.other_suns):
        raise RuntimeError(f"impostor delegate: {len(passes)} light passes for {len(scene.other_suns)} other suns")
    step = None if progress is None or not passes else (lambda f: progress(f / (1 + len(passes))))
    aovs = _render_pass(scene, settings, step or progress, cache, deep, auto)
    forms = aovs.pop("forms", None)
    if aovs.pop("reference", False) or not passes:
        return aovs
    stats = aovs["stats"]
    for k, lit in enumerate(passes):
        kept = cache.child(f"sun {k + 2}")
        if cache.get("forest") is not None:         # the packed volumes, shared (the same static records)
            kept.put("forest", cache.get("forest"))
        step = None if progress is None else (lambda f, k=k: progress((k + 1 + f) / (1 + len(passes))))
        part = _render_pass(lit, settings, step, kept, deep, auto, forms=forms)
        part.pop("forms", None)
        aovs["color"] += part["color"]     # the same rays, alpha and depth: each sun's colour added
        if deep:
            _add_deep(aovs["deep"], part["deep"])
        for key, value in part["stats"].items():
            if key.endswith("seconds"):
                stats[key] = stats.get(key, 0.0) + value
    stats["suns"] = 1 + len(passes)
    return aovs


def _add_deep(total, part) -> None:
    """Add a light pass's deep colour to the first pass's, sample by sample: the
    same texels and surfaces at the same depths (light does not move them),
    only the sky sample that closes a pixel missing where the pass has black
    behind it."""
    (n, s), (m, t) = total, part
    n, m = n.reshape(-1), m.reshape(-1)
    extra = n - m
    off = np.cumsum(n) - n
    if np.any((extra != 0) & (extra != 1)) or np.any(s[(off + n - 1)[extra == 1], 3] != 0.0):
        raise RuntimeError("impostor delegate: a sun's pass took other deep samples than the first")
    pixel = np.repeat(np.arange(len(m)), m)
    at = off[pixel] + np.arange(len(t)) - np.repeat(np.cumsum(m) - m, m)
    if not np.allclose(s[at, 3:], t[:, 3:], rtol=1e-6, atol=1e-6):
        raise RuntimeError("impostor delegate: a sun's pass took other deep samples than the first")
    s[at, :3] += t[:, :3]


def _render_pass(scene, settings, progress, cache, deep, auto, forms=None) -> dict:
    """One light pass of render (the scene's own sun, its dome if any). forms:
    the auto method's forms of this frame as the first pass chose them (the
    later passes draw the same trees the same way); the result's "forms" key
    gives them, its "reference" whether the frame is the reference's."""
    s = settings_of(settings)
    if auto is not None and s["mode"] != "blend":
        raise InputError("--method auto draws its impostors in the blend mode (not --impostor-mode paper)")
    if deep and s["mode"] == "paper" and not s["depth_sort"]:
        raise InputError("--deep: texels must be composited by their own depth (depth_sort=True)")
    t0 = time.perf_counter()
    # every instance has shadow cards in an emitted frame, even when its billboard is culled
    if len(scene.instances) and not scene.shadow_cards:
        raise InputError("impostor delegate: the scene has trees but no emitted billboards "
                         "(run `sylva emit`, or `sylva render`, which runs it)")
    sun_map = _card_maps(scene, cache)
    sky_map = _ground_sky(scene, cache, float(s["surface_map_pixels"]))
    tris, tri_mesh, mesh_color = packing.mesh_arrays(scene)
    shadow_tris = _shadow_casters(tris)
    cam = scene.camera
    W, H = cam.width, cam.height
    rgb = np.empty((H, W, 3), np.float32)      # the kernels write every pixel
    alpha = np.empty((H, W), np.float32)
    depth = np.empty((H, W), np.float32)
    stats = {}
    ground = Ground(tris, shadow_tris, tri_mesh, mesh_color)
    local = local_lights.for_impostors(scene)
    lights = dome_kernels.lights(scene, local=local)
    cap = max(1, int(deep))
    deep_s = np.zeros((H, W, cap, 6) if deep else (1, 1, 1, 6), np.float32)
    deep_n = np.zeros((H, W) if deep else (1, 1), np.int32)
    film = Film(rgb, alpha, depth, int(deep), deep_s, deep_n)
    camera = camera_of(cam, W, H)
    if s["mode"] == "blend":
        from sylva.kernels.blend import WEIGHTS, BlendOptions, Instances, Prototypes, bin_spheres, render_blended
        from sylva.method import viewblend
        from sylva.tools import warm

        missing = [g.asset for g in scene.prototypes if g.asset not in scene.bakes]
        if missing:
            raise InputError(f"impostor delegate (blend): no bake in memory for {missing[0]!r}")
        tiles_key = tuple((g.asset, scene.bakes[g.asset].content_hash) for g in scene.prototypes)
        h = hashlib.sha256(np.ascontiguousarray(scene.instances.to_world).tobytes())
        h.update(np.ascontiguousarray(scene.instances.prototype).tobytes())
        old = cache.get("blend-tiles")
        if old is None or old[0] != tiles_key:         # packs the tiles once per set of bakes
            # (pinned: the packed tiles are the bakes' own, taken over, the only copy in memory)
            cache.drop("blend-tiles")
            old = cache.put("blend-tiles", (tiles_key, h.hexdigest(), viewblend.pack(scene, scene.bakes)),
                            pinned=True)
        elif old[1] != h.hexdigest():                  # moved instances: only they are packed again
            old = cache.put("blend-tiles", (tiles_key, h.hexdigest(), viewblend.pack(scene, scene.bakes, reuse=old[2])),
                            pinned=True)
        pk = old[2]
        warm.wait(*background_kernels("blend"))     # their background compile, where the job started one
        drawn, level, counts = viewblend.frame_instances(pk, cam, s["lod"])
        layers = (np.zeros(0, np.int64), np.zeros((0, 6), np.float32))
        if auto is None and s["near"] == "volume":
            # the trees around the eye (and within near_radii), which no impostor stands for:
            # volume-rendered at the preview quality, composited with the texels by depth
            visible, inside = viewblend.visibility(pk, cam)
            near = visible & inside
            if float(s["near_radii"]) > 0:
                dist = np.linalg.norm(pk.inst_centre - np.asarray(cam.position, np.float64), axis=1)
                near |= visible & (dist <= float(s["near_radii"]) * pk.inst_radius) & (not cam.orthographic)
            if near.any():
                from sylva.render import volume

                off, samples, vstats = volume.render_layers(scene, near, volume.QUALITY["preview"],
                                                            cache.child("near-volume"))
                layers = (off, samples)
                stats.update(vstats)
                drawn = drawn & ~near
                counts["drawn"], counts["inside"] = int(drawn.sum()), 0
            stats["near_volume"] = int(near.sum())
        if auto is not None:
            from sylva.method import auto as method_auto
            from sylva.render import volume

            visible, inside = viewblend.visibility(pk, cam)
            steps = pk.proto_grid[pk.inst_proto][:, :2]
            offset = method_auto.view_offset(pk.inst_w2l, pk.inst_centre, cam.position, steps)
            offset[pk.proto_grid[pk.inst_proto][:, 6] > 0] = 0.25     # octahedral: a mean offset
            unbaked = np.zeros(len(visible), np.bool_)
            if forms is None:
                forms = auto.choose(cam, pk.inst_centre, pk.inst_radius, visible, inside, offset)
                # a tree whose views the bake does not hold (a bake made for other frames of the
                # auto method) is drawn as a volume
                unbaked = (forms.impostor != 0) & viewblend.unbaked_views(pk, cam, WEIGHTS[s["weights"]])
                if unbaked.any() and not forms.reference:
                    forms.impostor[unbaked], forms.volume[unbaked] = 0, True
                    if forms.state is not None:
                        forms.state[unbaked] = method_auto.VOLUME
            stats.update(forms.counts())
            stats["auto_unbaked"] = int(unbaked.sum())
            if forms.reference:
                # the reference renders every light itself: no light passes follow
                aovs = volume.render(scene, {}, progress, deep=deep, cache=cache.child("auto-reference"))
                aovs["stats"] = {**aovs.get("stats", {}), **stats}
                aovs["reference"] = True
                return aovs
            drawn = drawn & forms.impostor
            # k levels coarser: the level the LOD target over 2^k asks for (as --lod-target makes it)
            level = viewblend.frame_instances(pk, cam, s["lod"] * 0.5 ** forms.coarser)[1]
            counts["drawn"] = int(drawn.sum())
            counts["inside"] = int((visible & inside & ~forms.volume).sum())    # the volume form draws those
            if forms.volume.any():
                off, samples, vstats = volume.render_layers(scene, forms.volume, forms.volume_settings,
                                                            cache.child("auto-volume"))
                layers = (off, samples)
                stats.update(vstats)
        per_ray, views, clamped = viewblend.frame_views(pk, cam, level, s["views"], s["ray_cells"],
                                                          WEIGHTS[s["weights"]])
        stats.update(counts)
        stats["per_ray"] = int(per_ray[drawn != 0].sum())
        t_cover = time.perf_counter()
        # the drawn trees' first frame makes their cover
        cover = _neighbour_sky(scene, cache, drawn, pk.proto_box, s["sky_cover"] == "trees")
        stats["cover_seconds"] = time.perf_counter() - t_cover
        t_prep = time.perf_counter() - t0
        t1 = time.perf_counter()
        tile_off, tile_items = bin_spheres(*camera[:7], W, H, pk.inst_centre, pk.inst_radius, drawn)
        render_blended(camera, Instances(pk.inst_proto, pk.inst_w2l, pk.inst_centre, pk.inst_radius, level, per_ray,
                                         views, cover),
                       (tile_off, tile_items),
                       Prototypes(pk.proto_box, pk.proto_grid, pk.proto_centre, pk.proto_window, pk.node_slot,
                                  pk.node_off, pk.slot_basis),
                       (pk.slot_off, pk.slot_res, pk.slot_rect), (pk.tex, viewblend.HALF),
                       BlendOptions(int(s["iterations"]), WEIGHTS[s["weights"]], s["start"] == "nearest"),
                       ground, sun_map, sky_map, lights, film, clamped, layers)
        stats["clamped"] = int(clamped.sum())
    else:
        paths = sorted({q.texture for q in (*scene.billboards, *scene.shadow_cards)})
        tex_index = {p: i for i, p in enumerate(paths)}
        tex_args = _pack_textures([_texture(scene, p, cache) for p in paths])
        bb, bb_dscale, bb_tree = _pack_quads(scene.billboards, tex_index)
        t_prep = time.perf_counter() - t0
        t1 = time.perf_counter()
        render_impostors(camera, bool(s["depth_sort"]), Quads(*bb), bb_dscale, bb_tree, Textures(*tex_args), ground,
                         sun_map, sky_map, lights, film)
        stats["billboards"] = len(scene.billboards)
    if progress is not None:
        progress(1.0)
    stats.update({"prepare_seconds": t_prep, "render_seconds": time.perf_counter() - t1})
    extra = {}
    if deep:
        extra["deep"] = (deep_n, deep_s.reshape(-1, cap, 6)[np.arange(cap)[None, :] < deep_n.reshape(-1, 1)])
    notes = unrendered_lights(scene, s["mode"], local.base)
    if notes:
        extra["notes"] = notes
    if s["mode"] == "blend" and auto is not None:
        extra["forms"] = forms
    return {"color": rgb, "alpha": alpha, "depth": depth, "stats": stats, **extra}


def unrendered_lights(scene, mode: str = "blend", base: int | None = None) -> tuple[str, ...]:
    """A note per DistantLight direction without a light pass (scene.sun_passes:
    a frame from emitted layers, which hold the key sun's cards only) and per
    local light, which the bakes do not hold: how the impostors approximate it
    (scene/local_lights.ImpostorLights; the paper mode's textures have no dome
    share, so there it lights the surfaces only), or that they cannot (no sun
    or dome light baked to scale it from). base: the frame's ImpostorLights.base
    (None: worked out here)."""
    from sylva.scene.scene_index import luminance

    notes = []
    key = np.asarray(scene.sun.direction, np.float64)
    for sun in scene.other_suns[len(scene.sun_passes):]:
        angle = math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(sun.direction) @ key)))))
        share = luminance(sun.irradiance) / max(luminance(scene.sun.irradiance), 1e-30)
        name = ", ".join(sun.paths) or "a DistantLight"
        notes.append(f"DistantLight {name} ({angle:.0f} degrees from the key sun {', '.join(scene.sun.paths)}, "
                     f"{100 * share:.0f}% of its irradiance) is not rendered by the impostors: this frame has "
                     "no light pass for it (emitted layers hold the key sun's cards only; `sylva render` of the "
                     "shot, or --method volume, renders every DistantLight)")
    if not scene.local_lights:
        return tuple(notes)
    if base is None:
        base = local_lights.for_impostors(scene).base
    for light in scene.local_lights:
        if base == 0:
            notes.append(f"{light.kind} {light.path} lights the surfaces only in the impostors (unshadowed by the "
                         "trees), not the trees: their bakes hold no sun or dome light to scale its light on them "
                         "from (--method volume renders it)")
        elif mode == "paper":
            notes.append(f"{light.kind} {light.path} lights the surfaces only in the impostors' paper mode "
                         "(unshadowed by the trees), not the trees: its textures hold no dome share "
                         "(--impostor-mode blend approximates it on the trees, --method volume renders it)")
        else:
            how = "dome share" if base == 1 else "sun-lit part"
            notes.append(f"{light.kind} {light.path} is approximated by the impostors: on the trees from their "
                         f"baked {how}, on the surfaces unshadowed by the trees (docs/method.md, local lights; "
                         "--method volume renders it exactly)")
    return tuple(notes)
