"""The reference volume renderer, as a library: the volume delegate's frames
(`--method volume`, plugins/volume), the bake's views (plugins/bake:
prepare, render_orthographic) and the trees the impostor and auto delegates
volume-render (render_layers) all come from here.

Ray-marches every volume-tree instance in world space along perspective
camera rays, all trees on a ray marched together so overlapping instances
composite correctly, over the stage's meshes and sky. Light in UsdLux units
(the sun's irradiance, the dome's radiance, constant or a lat-long map;
docs/method.md): per voxel the
optical depth to the sun from shadow rays through the whole forest, so trees
shadow each other, and the dome's visibility over sky_directions directions
through the forest and the meshes; per surface an exact shadow ray to the sun
and a map of its cosine-weighted sky visibility. The light is made once per
forest and sun, for what a frame can see (the trees its rays can reach, the
sky-map tiles around the ground they hit: kernels/probe.py), and reused by every
frame of a job that passes its `cache` (render(..., cache=c) with the same
sylva.cache.Cache c each frame: what `sylva render` does), each frame making
what it newly sees.

Its settings are SETTINGS below, each with its default, domain and meaning
(`sylva plugins volume` prints them; `--quality` picks a preset of them).

Example::

    from sylva.render import volume
    from sylva.scene import scene_index
    scene = scene_index.read_scene(scene_index.open_stage("forest.usda"), 1)
    aovs = volume.render(scene, {"step": 0.5})
    aovs["color"].shape    # (720, 1280, 3) linear radiance
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import time

import numpy as np

from sylva import delegate
from sylva.errors import InputError
from sylva.kernels import dome as dome_kernels
from sylva.kernels.camera import Camera, Film, camera_of, tile_count
from sylva.kernels.probe import hidden_depth, seen_instances
from sylva.kernels.shadowmap import GROUP_COLUMNS
from sylva.kernels.volume import Looks, March, Surfaces, render_volume
from sylva.method import packing
from sylva.scene import local_lights

S = delegate.Setting
SETTINGS = delegate.Settings("volume", [
    S("step", 0.5, "camera-ray step, in voxels of the finest instance", low=0.0, low_open=True, high=1e3),
    S("light_step", 0.0, "shadow-ray step, in voxels; 0: exact (the trilinear field integrated cell by cell)",
      low=0.0, high=1e3),
    S("subsamples", 1, "sub-pixel rays per axis (2 gives 4 rays a pixel)", low=1, high=16),
    S("skip_empty", True, "skip empty 4^3 occupancy blocks (changes no pixel)"),
    S("min_transmittance", 1e-5, "stop a ray once this little light gets through", low=0.0, high=1.0,
      high_open=True),
    S("sky_directions", 64, "dome directions per voxel (equal solid angles)", low=1, high=4096),
    S("sky_stride", 1, "dome light on every n-th voxel point, interpolated", low=1, high=64),
    S("surface_directions", 64, "dome directions per exact surface sample (cosine-weighted, turned per sample)",
      low=1, high=4096),
    S("map_directions", packing.SURFACE_MAP_DIRECTIONS, "dome directions per surface sky-map texel (fixed: 64 "
      "alias the crowns' sky shadows on the ground; method/packing.SURFACE_MAP_DIRECTIONS)", low=1, high=4096),
    S("surface_step", packing.SURFACE_MAP_STEP, "surface sky-map texel, in voxels of the finest tree", low=0.0,
      low_open=True, high=1e3),
    S("surface_map_pixels", 0.0, "a far surface reads a coarser level of its sky map, whose texel spans up to "
      "this many of its pixels (each coarse texel the mean over its area), so a frame makes the texels its "
      "pixels need, not the ground's whole area; 0: the finest level everywhere (the converged reference)",
      low=0.0, high=64.0),
    S("sun_shadows", "hybrid", "exact: a shadow ray to the sun from every camera sample; grid: the per-voxel "
      "optical depth, interpolated (faster, darker near lit edges); hybrid: exact where the camera sees more "
      "than exact_above of the light, grid elsewhere", choices=("exact", "grid", "hybrid")),
    S("sky_shadows", "hybrid", "the same choice for the dome: exact sums the sky_exact_directions from every "
      "tree sample and the surface_directions from every surface point near the trees; grid reads the "
      "per-voxel light and the surfaces' sky maps; hybrid sums where the camera sees more than sky_exact_above "
      "and reads the rest. hybrid is within 1% of Mitsuba 3 on every volume of benchmarks/accuracy.py, grid "
      "2-3.5% brighter at dense surfaces (the light interpolated between voxel points); grid is the fast "
      "preview", choices=("exact", "grid", "hybrid")),
    S("sky_rotate", True, "exact dome sums turn their directions at random per camera sample (the same on every "
      "run), so the sum's error averages out over a pixel"),
    S("sky_seed", 0, "which random turning (0, 1, ...): two seeds give two equally converged renders, whose "
      "difference is the reference's own noise floor", low=0, high=2 ** 31 - 1),
    S("resolution_scale", 1.0, "render at this fraction of the camera's width and height, then scale the image "
      "up to them (colour and alpha bilinear, depth nearest): 0.5 is a quarter of the rays", low=0.0,
      low_open=True, high=1.0),
    S("sky_light_step", 1.0, "shadow-ray step of the stored dome light (per voxel, surface sky maps), in voxels; "
      "0: exact. With hybrid it serves only what is seen through less than sky_exact_above", low=0.0, high=1e3),
    S("exact_above", 0.01, "sun_shadows hybrid: the camera-transmittance threshold (above 1: no sample is "
      "exact, below 0: every sample is)"),
    S("sky_exact_above", 0.1, "sky_shadows hybrid: the same for the dome's sums"),
    S("sky_exact_directions", 16, "directions of a camera sample's own dome sum (equal solid angles, turned per "
      "sample, so the pixel's samples average the sum's error out)", low=1, high=4096),
], presets={
    # `sylva render --method volume --quality NAME`: presets on the measured speed-accuracy frontier
    # (benchmarks/frontier.py; each preset's FLIP against final and its seconds are in the README).
    # final: the defaults, the converged reference. preview: the light read from the per-voxel grids
    # (no exact sun or dome sums) at a voxel a step. draft: the same at two voxels a step, the dome
    # every other voxel from 16 directions, on a quarter of the rays (half the width and height).
    "final": {},
    "preview": {"sun_shadows": "grid", "sky_shadows": "grid", "step": 1.0, "light_step": 1.0},
    "draft": {"sun_shadows": "grid", "sky_shadows": "grid", "step": 2.0, "light_step": 2.0, "sky_stride": 2,
              "sky_directions": 16, "resolution_scale": 0.5},
})
del S
DEFAULTS = SETTINGS.defaults
QUALITY = SETTINGS.presets
ROWS_PER_CHUNK = 16
# `sylva warm`'s renders of this delegate (extra arguments): the defaults (the exact and hybrid
# light) and preview (the grids' light) call different kernels
WARM = (("the volume", []), ("the volume at preview", ["--quality", "preview"]))


def _settings(given: dict | None) -> dict:
    """The settings over their defaults, each checked (SETTINGS.check)."""
    return SETTINGS.check(given)


def check(job, scene) -> None:
    """Before any work: a deep pixel is one camera ray's samples."""
    for key in ("subsamples", "resolution_scale"):
        if job.deep and job.settings[key] != 1:
            raise InputError(f"--deep: a deep pixel holds one camera ray's samples; -s {key}="
                             f"{job.settings[key]:g} must be 1")


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """The rendered size for resolution_scale: each side rounded, at least 1 pixel."""
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


def _axis(n_out: int, n_in: int):
    """Bilinear taps along one axis, pixel centres aligned: (i0, i1, weight of i1)."""
    x = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    x = np.clip(x, 0.0, n_in - 1)
    i0 = np.floor(x).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (x - i0).astype(np.float32)


def upscale(image: np.ndarray, height: int, width: int, nearest: bool = False) -> np.ndarray:
    """image (h, w) or (h, w, c) resampled to (height, width): bilinear between
    pixel centres (clamped at the borders), or the nearest pixel (depth, where
    a blend of a near and a far surface is a depth neither has)."""
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    y0, y1, fy = _axis(height, h)
    x0, x1, fx = _axis(width, w)
    if nearest:
        return image[np.where(fy < 0.5, y0, y1)][:, np.where(fx < 0.5, x0, x1)]
    shape = (-1,) + (1,) * (image.ndim - 1)
    rows = image[y0] * (1 - fy).reshape(shape) + image[y1] * fy.reshape(shape)
    shape = (1, -1) + (1,) * (image.ndim - 2)
    return (rows[:, x0] * (1 - fx).reshape(shape) + rows[:, x1] * fx.reshape(shape)).astype(image.dtype)


def upscale_aovs(rgb, alpha, depth, height: int, width: int):
    """A frame rendered smaller (resolution_scale) at (height, width): colour and
    alpha bilinear, depth the nearest pixel (upscale). Either delegate's."""
    return (upscale(rgb, height, width), upscale(alpha, height, width),
            upscale(depth, height, width, nearest=True))


def _store(cache):
    """The caller's cache, or one for this call alone (no budget to keep to)."""
    from sylva.cache import Cache

    return Cache.unbounded() if cache is None else cache


def _packed(scene, store) -> packing.Forest:
    """The scene's trees packed as the kernels take them (packing.pack), once for
    the frames of a job that share them: keyed by the prototypes' grids (the
    scene index hands every frame the same arrays of a field), their look and
    the instances. Packing the detailed forest's eight 192^3 trees took about
    4 s a frame. What prepare attaches (meshes, light, sky maps) is attached
    again every frame."""
    h = hashlib.sha256(np.ascontiguousarray(scene.instances.prototype).tobytes())
    h.update(np.ascontiguousarray(scene.instances.to_world).tobytes())
    key = (tuple((id(g.density), id(g.color), float(g.gamma), str(g.shading), float(g.anisotropy),
                  tuple(float(v) for v in g.origin), tuple(float(v) for v in g.spacing)) for g in scene.prototypes),
           h.hexdigest())
    kept = store.get("packed", key)
    if kept is None:       # the grids are held with it: their ids stay theirs while the entry lives
        store.drop("packed")
        kept = store.put("packed", ([(g.density, g.color) for g in scene.prototypes], packing.pack(scene)), key)
    return kept[1]


def prepare(scene, settings: dict | None = None, cache=None, seen: bool = False,
            only: np.ndarray | None = None) -> packing.Forest:
    """Pack the scene and attach the light: per voxel (the sun, the dome) and
    per surface (the dome's visibility maps). cache: a sylva.cache.Cache the caller
    keeps for a job (a shot's frames); the light of the last forest and sun stays in it,
    so later frames of the same forest make only what they add. Without one the
    light is made for this call alone.

    seen=False: the light of every instance and every surface texel.
    seen=True (what render does): only what the scene's camera can reach
    (kernels.probe): the trees its rays can sample, the sky-map tiles around
    the surface points they hit. A frame then pays for the forest it sees;
    its pixels are the same.

    only (a bool per instance): the light of these instances alone and no
    surface maps (render_layers: the trees the camera draws as volumes, over
    meshes another pass shades)."""
    s = _settings(settings)
    store = _store(cache)
    forest = _packed(scene, store)
    packing.attach_meshes(forest, scene)
    dome = scene.has_dome
    sky = (int(s["sky_directions"]), int(s["sky_stride"]), int(s["map_directions"]),
           float(s["surface_step"])) if dome else ()
    if dome and s["surface_map_pixels"] > 0:
        sky = sky + (packing.SKY_MAP_FORM, float(s["surface_map_pixels"]))
    # what the stored light depends on: grid and hybrid store the same light
    stored = {key: "exact" if s[key] == "exact" else "stored" for key in ("sun_shadows", "sky_shadows")}
    sky = sky + (stored["sun_shadows"], stored["sky_shadows"], float(s["sky_light_step"]))
    key = packing.light_key(scene, s["light_step"], bool(s["skip_empty"]), sky)
    light = store.get("light", key)
    if light is None:
        # one forest at a time: the light of many trees is large (the old goes before the new is made)
        store.drop("light")
        skip = bool(s["skip_empty"])
        pool = packing.LightPool(forest, scene.sun.direction, s["light_step"] * forest.min_spacing, skip,
                                 sky[0] if dome and s["sky_shadows"] != "exact" else 0, sky[1] if dome else 1,
                                 s["sun_shadows"] != "exact", s["sky_light_step"] * forest.min_spacing)
        tiles = None
        if dome and len(forest.tris):
            tiles = packing.SkyTiles(forest, s["sky_light_step"] * forest.min_spacing, skip, sky[2],
                                     sky[3] * forest.min_spacing, packing.SKY_REACH * packing.trees_extent(forest),
                                     float(s["surface_map_pixels"]))
        light = store.put("light", (pool, tiles), key)
    pool, tiles = light
    t0 = time.perf_counter()
    made = 0
    if only is not None:
        made = pool.add(forest, np.flatnonzero(only))
        tiles = None
    elif seen:
        cam = scene.camera
        camera = camera_of(cam, cam.width, cam.height)
        ss = int(s["subsamples"])
        have = pool.have()
        if not have.all():
            marked = np.zeros(len(have), np.bool_)
            seen_instances(camera, ss, bool(s["skip_empty"]), hidden_depth(float(s["min_transmittance"])),
                           forest.tris, packing.grids(forest), forest.bvh, have, marked)
            made = pool.add(forest, np.flatnonzero(marked))
        if tiles is not None:
            tiles.ensure_seen(forest, camera, ss)
    else:
        made = pool.add(forest, np.arange(len(forest.inst_proto)))
        if tiles is not None:
            tiles.fill_all(forest)
    pool.attach(forest)
    if tiles is not None:
        tiles.attach(forest)
    forest.light_samples = pool.samples + (tiles.samples if tiles is not None else 0)
    forest.made = {"instances": made, "lit": int(pool.have().sum()), "seconds": time.perf_counter() - t0,
                   "tiles": tiles.tiles_done() if tiles is not None else 0,
                   "tiles_total": tiles.tiles_total() if tiles is not None else 0}
    return forest


def _exact_t(s, key: str) -> float:
    """The camera transmittance above which a sample traces its own light rays
    (sun_shadows / sky_shadows: exact everywhere, hybrid above exact_above, grid never)."""
    threshold = s["exact_above" if key == "sun_shadows" else "sky_exact_above"]
    return {"exact": -1.0, "grid": 2.0}.get(s[key], float(threshold))


def _groups(forest, meshes: bool):
    """The forest as render_volume takes it: (grids, looks, bvh, surfaces)."""
    if meshes:
        surfaces = Surfaces(forest.tris, forest.tri_mesh, forest.mesh_color, forest.tri_group, forest.groups,
                            forest.sky_map)
    else:
        surfaces = Surfaces(np.zeros((0, 3, 3)), np.zeros(0, np.int64), np.zeros((1, 3)), np.zeros(0, np.int64),
                            np.zeros((1, GROUP_COLUMNS)), np.ones((1, 1), np.float32))
    return (packing.grids(forest), Looks(forest.rgba, forest.light, forest.light_off, forest.nch, forest.shading,
                                    forest.aniso), forest.bvh, surfaces)


def _march(s, forest, dome: bool, row0: int, depth_mode: int, depth_origin: float, drawn=None,
           spots: np.ndarray | None = None, dome_share: np.ndarray | None = None) -> March:
    """How render_volume marches: for the half-opacity depth (depth_mode 1) room for
    every segment a ray can take through the trees' bounding box (no line crosses
    a box for longer than its diagonal), so no depth is cut short."""
    dt = s["step"] * forest.min_spacing
    segments = 0
    if depth_mode == 1:
        diagonal = float(np.linalg.norm(forest.bvh.node_hi[0] - forest.bvh.node_lo[0]))
        segments = int(math.ceil(diagonal / dt)) + 2
    sky_dirs = packing.sphere_directions(int(s["sky_exact_directions"])) if dome else np.zeros((1, 3))
    return March(int(row0), int(s["subsamples"]), dt, s["light_step"] * forest.min_spacing, bool(s["skip_empty"]),
                 _exact_t(s, "sun_shadows"), float(s["min_transmittance"]), int(depth_mode), float(depth_origin),
                 segments, sky_dirs, forest.tris if forest.tris is not None else np.zeros((0, 3, 3)),
                 _exact_t(s, "sky_shadows") if dome else 2.0, int(s["sky_seed"]) if s["sky_rotate"] else -1,
                 int(s["surface_directions"]) if dome and s["sky_shadows"] != "grid" else 0,
                 np.zeros(0, np.uint8) if drawn is None else np.ascontiguousarray(drawn, np.uint8),
                 local_lights.patches(()) if spots is None else spots,
                 np.zeros((0, 0, 3), np.float32) if dome_share is None else dome_share)


def _samples(tile_samples) -> int:
    if (tile_samples < 0).any():
        raise RuntimeError("volume delegate: a ray needed more depth segments than were made room for")
    return int(tile_samples.sum())


def render(scene, settings: dict | None = None, progress=None, deep: int = 0, cache=None) -> dict:
    """AOVs of one frame: color (H, W, 3) linear, alpha (H, W), depth (H, W) camera depth;
    with deep > 0 also "deep": (count (H, W) int32, samples (N, 6) float32: r g b a z zback,
    pixel by pixel in row order, front to back, at most `deep` a pixel). cache: see
    prepare (the light, kept across a job's frames)."""
    s = _settings(settings)
    if deep and int(s["subsamples"]) != 1:
        raise InputError(f"--deep: a deep pixel holds one camera ray's samples; subsamples "
                         f"{s['subsamples']} must be 1")
    if deep and s["resolution_scale"] != 1:
        raise InputError(f"--deep: a deep pixel holds one camera ray's samples; resolution_scale "
                         f"{s['resolution_scale']} must be 1")
    store = _store(cache)
    # a pass a DistantLight direction, the key sun's with the dome; each keeps its own light
    passes = [(scene, store, None)] + [(sun_alone(scene, sun), store.child(f"sun {i + 2}"),
                                        (0.0, 0.0, 0.0)) for i, sun in enumerate(scene.other_suns)]
    total, stats = None, {}
    for k, (lit, kept, background) in enumerate(passes):
        step = None if progress is None else (lambda f, k=k: progress((k + f) / len(passes)))
        frame = _frame(lit, s, kept, deep, step, background)
        if total is None:
            total = frame
        else:       # light adds: the same rays, alpha and depth; each sun's colour summed
            total["color"] += frame["color"]
            if deep:
                if not np.array_equal(total["deep"][0], frame["deep"][0]):
                    raise RuntimeError("volume delegate: a sun's pass took other deep samples than the first")
                total["deep"][1][:, :3] += frame["deep"][1][:, :3]
        for key, value in frame["stats"].items():
            stats[key] = value if key == "step" else stats.get(key, 0) + value
    stats["suns"] = len(passes)
    total["stats"] = stats
    return total


def sun_alone(scene, sun):
    """The scene lit by `sun` alone (another DistantLight's pass): no dome, no
    local lights, black behind. Every light adds (single scattering and direct surface light are
    linear in it), so a frame is the sum of its suns' passes, the first with the
    dome."""
    return dataclasses.replace(scene, sun=sun, other_suns=(), local_lights=(), sky=np.zeros(3), dome=None)


def _frame(scene, s, cache, deep, progress, background) -> dict:
    """One pass of render: the scene's key sun and dome (background None: the dome behind)."""
    t_start = time.perf_counter()
    forest = prepare(scene, s, cache, seen=True)
    t_light = time.perf_counter() - t_start
    cam = scene.camera
    W, H = scaled_size(cam.width, cam.height, float(s["resolution_scale"]))
    rgb = np.zeros((H, W, 3), np.float32)
    alpha = np.zeros((H, W), np.float32)
    depth = np.zeros((H, W), np.float32)
    samples = 0
    grids, looks, tree, surfaces = _groups(forest, True)
    camera = camera_of(cam, W, H)
    lights = dome_kernels.lights(scene, background, int(s["sky_exact_directions"]), int(s["surface_directions"]))
    spots = local_lights.patches(scene.local_lights)     # sphere, rect, disk, cylinder lights: exact shadow rays
    cap = max(1, int(deep))
    deep_counts, deep_parts = [], []
    t0 = time.perf_counter()
    for r0 in range(0, H, ROWS_PER_CHUNK):
        r1 = min(H, r0 + ROWS_PER_CHUNK)
        tile_samples = np.zeros(tile_count(r1 - r0, W), np.int64)
        deep_s = np.zeros((r1 - r0, W, cap, 6) if deep else (1, 1, 1, 6), np.float32)
        deep_n = np.zeros((r1 - r0, W) if deep else (1, 1), np.int32)
        render_volume(camera, _march(s, forest, scene.has_dome, r0, 0, 0.0, spots=spots), grids, looks, tree,
                      surfaces, lights, Film(rgb[r0:r1], alpha[r0:r1], depth[r0:r1], int(deep), deep_s, deep_n),
                      tile_samples)
        samples += _samples(tile_samples)
        if deep:
            deep_counts.append(deep_n)
            deep_parts.append(deep_s.reshape(-1, cap, 6)[np.arange(cap)[None, :] < deep_n.reshape(-1, 1)])
        if progress is not None:
            progress(r1 / H)
    if (W, H) != (cam.width, cam.height):
        rgb, alpha, depth = upscale_aovs(rgb, alpha, depth, cam.height, cam.width)
    t_render = time.perf_counter() - t0
    extra = {"deep": (np.concatenate(deep_counts), np.concatenate(deep_parts))} if deep else {}
    return {"color": rgb, "alpha": alpha, "depth": depth, **extra,
            "stats": {"light_seconds": t_light, "render_seconds": t_render,
                      "samples": samples, "light_samples": forest.light_samples,
                      "sky_seconds": forest.sky_seconds, "lit_instances": forest.made["lit"],
                      "lit_new": forest.made["instances"], "sky_tiles": forest.made["tiles"],
                      "sky_tiles_total": forest.made["tiles_total"],
                      "step": s["step"] * forest.min_spacing}}


LAYER_SAMPLES = 16     # render_layers: deep samples a pixel (beyond, the rest merge into the last)


def render_layers(scene, drawn: np.ndarray, settings: dict | None = None, cache=None,
                  cap: int = LAYER_SAMPLES) -> tuple[np.ndarray, np.ndarray, dict]:
    """The trees of `drawn` (a bool per instance) volume-rendered as the
    reference renders them, as each pixel's front-to-back samples for another
    pass to composite by depth (the auto method, with the impostor pass): no
    meshes, no sky behind. Every tree still shadows them and hides their dome
    (the light is the reference's, made for these instances), and the local
    lights light them as the reference's (their patches' shadow rays). Returns
    (offsets (H W + 1) int64, samples (N, 6) float32: premultiplied r g b,
    alpha, camera depth front and back; see kernels/deep.py), stats."""
    s = _settings(settings)
    drawn = np.asarray(drawn, np.bool_)
    t_start = time.perf_counter()
    forest = prepare(scene, s, cache, only=drawn)
    t_light = time.perf_counter() - t_start
    cam = scene.camera
    W, H = cam.width, cam.height
    grids, looks, tree, surfaces = _groups(forest, False)
    camera = camera_of(cam, W, H)
    lights = dome_kernels.lights(scene, (0.0, 0.0, 0.0), int(s["sky_exact_directions"]), int(s["surface_directions"]))
    spots = local_lights.patches(scene.local_lights)     # the local lights too, as the reference lights them
    s = {**s, "subsamples": 1}
    counts, parts = [], []
    samples = 0
    t0 = time.perf_counter()
    for r0 in range(0, H, ROWS_PER_CHUNK):
        r1 = min(H, r0 + ROWS_PER_CHUNK)
        tile_samples = np.zeros(tile_count(r1 - r0, W), np.int64)
        deep_s = np.zeros((r1 - r0, W, cap, 6), np.float32)
        deep_n = np.zeros((r1 - r0, W), np.int32)
        band = (np.zeros((r1 - r0, W, 3), np.float32), np.zeros((r1 - r0, W), np.float32),
                np.zeros((r1 - r0, W), np.float32))
        render_volume(camera, _march(s, forest, scene.has_dome, r0, 0, 0.0, drawn, spots=spots), grids, looks, tree,
                      surfaces, lights, Film(*band, int(cap), deep_s, deep_n), tile_samples)
        samples += _samples(tile_samples)
        counts.append(deep_n.ravel())
        parts.append(deep_s.reshape(-1, cap, 6)[np.arange(cap)[None, :] < deep_n.reshape(-1, 1)])
    count = np.concatenate(counts)
    offsets = np.zeros(len(count) + 1, np.int64)
    np.cumsum(count, out=offsets[1:])
    stats = {"volume_light_seconds": t_light, "volume_render_seconds": time.perf_counter() - t0,
             "volume_samples": samples, "volume_trees": int(drawn.sum())}
    return offsets, np.concatenate(parts) if parts else np.zeros((0, 6), np.float32), stats


def render_orthographic(scene, forest, to_world: np.ndarray, window: float, resolution: int,
                        settings: dict | None = None, background=(0.0, 0.0, 0.0),
                        depth_origin: float = 0.0, dome_share: bool = False) -> dict:
    """Parallel-ray view of the scene's trees (no meshes) through a square window.

    to_world: 4x4 whose columns are the window's right, up and back axes and its
    centre; rays travel along -back. Depth is paper 3.1's: the distance
    along the ray where the opacity reaches half of its final value, measured
    from the window plane less depth_origin (0 where a pixel stays empty). Used by the bake, so a fixed-direction texture and
    the reference share every kernel and the light. dome_share: also "dome", the
    colour the dome alone lights (the sun's share left out), from the same march.
    """
    s = _settings(settings)
    rgb = np.zeros((resolution, resolution, 3), np.float32)
    alpha = np.zeros((resolution, resolution), np.float32)
    depth = np.zeros((resolution, resolution), np.float32)
    samples = np.zeros(tile_count(resolution, resolution), np.int64)
    s = {**s, "subsamples": 1}
    camera = Camera(np.ascontiguousarray(to_world, np.float64), True, 1.0, float(window), float(window), 0.0, 0.0,
                    0.0, 1e30, int(resolution), int(resolution))
    lights = dome_kernels.lights(scene, background, int(s["sky_exact_directions"]), int(s["surface_directions"]))
    dome = np.zeros((resolution, resolution, 3) if dome_share else (0, 0, 3), np.float32)
    render_volume(camera, _march(s, forest, scene.has_dome, 0, 1, depth_origin, dome_share=dome),
                  *_groups(forest, False), lights,
                  Film(rgb, alpha, depth, 0, np.zeros((1, 1, 1, 6), np.float32), np.zeros((1, 1), np.int32)),
                  samples)
    out = {"color": rgb, "alpha": alpha, "depth": depth, "samples": _samples(samples)}
    if dome_share:
        out["dome"] = dome
    return out
