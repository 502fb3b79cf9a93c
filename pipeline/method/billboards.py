"""Billboards and shadow cards of one frame (paper 3.2, 4), in memory.

Per instance the camera can see: the view direction in the instance's own
frame picks four baked views, warped and blended into a view texture at the
LOD resolution P' = P / P_s (P_s = D_t / D_s, times the forest's lodTarget),
clamped to the baked resolution. Instances of one prototype, and consecutive
frames, share one texture when their resolutions agree after rounding up to a
multiple of 8 and their view directions fall in the same bin of
max(SHARE_DEGREES, 4 e / P' radians) in azimuth and elevation, e the
synthesis's view_error: a view within half a bin of the bin's centre sees the
texture's texels at the tree's edge depth (half the window) moved by at most
P' * (2 e / P') / 2 = e texels.

`make(context, frame, atlas)` gives a `Frame`: every instance's billboard,
shadow card (facing the baked sun variant nearest to the scene's sun) and sky
card (facing up) as `QuadSpec`s, and the frame's view atlas as half floats
(R G B premultiplied, A, Z in billboard half-widths). The emit stage writes
them as files (a USD layer and an EXR atlas); the impostor delegate renders
them from memory (`Frame.records`).

Awkward cases: azimuth wraps at 360; at the poles azimuth is 0 by convention;
a view outside the baked elevations is clamped to the nearest baked cell (one
warning per prototype); instances behind the camera or outside the frustum are
culled; an instance the camera is inside of is culled (an impostor cannot
stand for it; the volume method can).

The method in the project's words: docs/method.md, sections 3 and 4.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from sylva.method import viewtex
from sylva.method.demand import direction_angles, sphere_visible
from sylva.scene import records

ROOT = "/World/SylvaEmit"      # the prim the frame layers author the quads under (and the clip set's)
SHARE_DEGREES = 1.0


@dataclass
class FrameContext:
    """What one frame's billboards are made from: the scene, its bakes, how
    view textures are synthesised and at what LOD."""
    scene: records.Scene          # the frame's scene, prototypes carrying their bake records
    bakes: dict                   # asset -> viewtex.BakedTree
    synthesis: viewtex.Synthesis = field(default_factory=viewtex.Synthesis)   # warp, supersample, view_error
    lod_target: float | None = None   # texels per screen pixel; None: the forest's lodTarget
    warnings: list = field(default_factory=list)

    @property
    def lod(self) -> float:
        value = self.lod_target if self.lod_target is not None else self.scene.forest.get("lodTarget")
        return float(value or 1.0)


def _lod_resolution(bake: viewtex.BakedTree, window_world: float, dist: float, cam, lod: float) -> int:
    if cam.orthographic:
        pixel = cam.h_aperture / cam.width
    else:
        pixel = dist / (cam.focal_length / cam.h_aperture * cam.width)
    n = math.ceil(window_world / pixel * lod)
    return int(min(bake.resolution, max(8, 8 * math.ceil(n / 8))))


def _bin(value: float, origin: float, bake_step: float, want: float) -> tuple[int, float]:
    """(bin index, bin width) of an angle in bins of about `want` degrees that
    subdivide the bake grid's step evenly, counted from origin."""
    k = max(1, math.ceil(bake_step / want - 1e-9))
    width = bake_step / k
    return round((value - origin) / width), width


def frame_needs(context: FrameContext):
    """Per instance: what the frame needs. Returns (entries, textures, stats)."""
    scene = context.scene
    cam = scene.camera
    lod = context.lod
    entries, textures, stats = [], {}, {"culled": 0, "inside": 0, "clamped": 0, "reused": 0}
    for n, (p, m) in enumerate(zip(scene.instances.prototype, scene.instances.to_world)):
        grids = scene.prototypes[p]
        bake = context.bakes[grids.asset]
        c_local = bake.centre
        half = bake.window / 2
        lin = m[:3, :3]
        centre = lin @ c_local + m[:3, 3]
        radius_world = half * float(np.linalg.norm(lin, axis=0).max())
        if not sphere_visible(cam, centre, radius_world):
            stats["culled"] += 1
            entries.append(None)
            continue
        eye = cam.position if not cam.orthographic else centre - cam.forward * 1e6
        dist = float(np.linalg.norm(eye - centre))
        w2l = np.linalg.inv(m)
        local_eye = w2l[:3, :3] @ eye + w2l[:3, 3]
        lo, hi = grids.local_box
        if np.all(local_eye >= lo) and np.all(local_eye <= hi):
            stats["inside"] += 1          # an impostor cannot stand for a tree around the camera
            entries.append(None)
            continue
        az, el = direction_angles(local_eye - c_local)
        res = _lod_resolution(bake, bake.window * float(np.linalg.norm(lin, axis=0).max()), dist, cam, lod)
        # a view change whose parallax stays under view_error texels is taken as
        # invisible at this resolution: views share the texture made at their
        # bin's centre (bins subdivide the bake grid, so a baked direction is a
        # centre and gets its tile exactly)
        step = max(SHARE_DEGREES, math.degrees(4.0 * float(context.synthesis.view_error) / res))
        b_az, w_az = _bin(az % 360.0, 0.0, bake.az_step, step)
        b_az %= max(1, round(360.0 / w_az))
        b_el, w_el = _bin(el, -90.0, bake.el_step, step)
        key = (grids.asset, res, b_az, b_el)
        if key not in textures:
            textures[key] = (grids.asset, b_az * w_az, min(90.0, max(-90.0, -90.0 + b_el * w_el)), res)
        entries.append((n, key, az, el))
    return entries, textures, stats


def pack_atlas(sizes: dict) -> tuple[int, int, dict]:
    """Shelf packing of square tiles: (width, height, key -> (x, y))."""
    order = sorted(sizes, key=lambda k: -sizes[k])
    area = sum(s * s for s in sizes.values())
    width = max([sizes[k] for k in order] + [int(math.ceil(math.sqrt(area) / 8) * 8)]) if order else 8
    x = y = shelf = 0
    places = {}
    for k in order:
        s = sizes[k]
        if x + s > width:
            x, y, shelf = 0, y + shelf, 0
        places[k] = (x, y)
        x += s
        shelf = max(shelf, s)
    return width, max(8, y + shelf), places


@dataclass
class QuadSpec:
    """One emitted quad as the frame layer authors it (corners (-1,-1) (1,-1)
    (1,1) (-1,1) in world space); `record()` gives the records.Quad that the
    scene index reads back from the layer, so the in-memory render path and
    the written files describe the same quads."""
    kind: str                    # billboard, shadow (faces the sun) or sky (faces up)
    instance: int
    centre: np.ndarray
    right: np.ndarray            # half-extent vectors, world units
    up: np.ndarray
    normal: np.ndarray
    rect: tuple                  # uv rect in the texture (image convention)
    texture: str                 # the atlas, shadow or sky-shadow file
    resolution: int = 0
    visible: bool = True

    @property
    def corners(self) -> np.ndarray:
        c, r, u = self.centre, self.right, self.up
        return np.asarray([c - r - u, c + r - u, c + r + u, c - r + u], np.float32)

    def record(self) -> records.Quad:
        w = self.corners.astype(np.float64)      # as the layer stores them (point3f)
        right, up = (w[1] - w[0]) / 2, (w[3] - w[0]) / 2
        normal = np.cross(right, up)
        normal /= np.linalg.norm(normal)
        return records.Quad(instance=self.instance, centre=w.mean(axis=0), right=right, up=up, normal=normal,
                            uv_rect=np.asarray(self.rect, np.float32).astype(np.float64), texture=self.texture,
                            depth_scale=float(np.linalg.norm(right)))


def _unit(v):
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


def card_quads(scene, bakes) -> list:
    """Per instance its shadow card (facing the baked sun variant nearest to the
    scene's sun) and its sky card (facing up): [(shadow, sky), ...]. They depend
    on the instances, the bakes and the sun, not on the camera."""
    out = []
    for n, (p, m) in enumerate(zip(scene.instances.prototype, scene.instances.to_world)):
        bake = bakes[scene.prototypes[p].asset]
        lin = m[:3, :3]
        centre = lin @ bake.centre + m[:3, 3]
        half = bake.window / 2
        local_sun = np.linalg.solve(lin, scene.sun.direction)
        k = bake.shadow_variant(local_sun / np.linalg.norm(local_sun))
        pair = []
        for kind, basis, rect, path in (("shadow", bake.shadow_bases[k], bake.shadow_rects[k], bake.shadow_path),
                                        ("sky", bake.sky_basis, (0.0, 0.0, 1.0, 1.0), bake.sky_path)):
            c_right, c_up = lin @ basis[0] * half, lin @ basis[1] * half   # rows right, up, back (own frame)
            pair.append(QuadSpec(kind, n, centre, c_right, c_up, _unit(np.cross(c_right, c_up)),
                                 tuple(float(v) for v in rect), str(path)))
        out.append(tuple(pair))
    return out


def billboard_quads(context: FrameContext, entries, textures, places, width, height, atlas: str) -> list:
    """Per instance its billboard (perpendicular to its view direction; zero-sized
    and invisible when culled), uv rects into the frame's atlas."""
    scene = context.scene
    out = []
    for n, (p, m) in enumerate(zip(scene.instances.prototype, scene.instances.to_world)):
        bake = context.bakes[scene.prototypes[p].asset]
        lin = m[:3, :3]
        centre = lin @ bake.centre + m[:3, 3]
        half = bake.window / 2
        entry = entries[n]
        if entry is not None:
            _, key, az, el = entry
            frame_b = viewtex.view_frame(az, el)           # columns back, right, up (own frame)
            right, up, back = lin @ frame_b[:, 1] * half, lin @ frame_b[:, 2] * half, lin @ frame_b[:, 0]
            x, y = places[key]
            res = textures[key][3]
            rect = (x / width, y / height, (x + res) / width, (y + res) / height)
        else:
            right, up, back = np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.0])
            rect, res = (0.0, 0.0, 0.0, 0.0), 0
        out.append(QuadSpec("billboard", n, centre, right, up, back / (np.linalg.norm(back) or 1.0), rect, atlas,
                            int(res), entry is not None))
    return out


@dataclass
class Frame:
    """What the emit makes for one frame, before any file: its quads (every
    instance's billboard, shadow card and sky card, in that order) and the
    view atlas as half floats (R G B premultiplied, A, Z in billboard half-widths)."""
    frame: float
    quads: list
    atlas: np.ndarray
    textures: int
    texels: int
    stats: dict
    seconds: float

    def records(self, atlas_name: str):
        """(billboards, shadow and sky cards, {texture name: float32 array}) as
        the impostor delegate reads them; the cards' textures are the bakes'."""
        bbs = [q for q in self.quads if q.kind == "billboard"]
        cards = [q for q in self.quads if q.kind == "shadow"] + [q for q in self.quads if q.kind == "sky"]
        return (tuple(q.record() for q in bbs if q.visible), tuple(q.record() for q in cards),
                {atlas_name: self.atlas.astype(np.float32)})


def make(context: FrameContext, frame: float, atlas: str, cards: list | None = None) -> Frame:
    """The frame's quads and view atlas (`atlas` names it in the billboards).
    cards: card_quads() of this scene when the caller holds them already."""
    t0 = time.perf_counter()
    entries, textures, stats = frame_needs(context)
    # a texture depends only on its key (the bin centre's direction): the ones
    # earlier frames made are reused (consecutive frames see most trees alike)
    def cached(key):
        return key, context.synthesis

    todo = {key: v for key, v in textures.items() if cached(key) not in context.bakes[v[0]].views}
    for asset, az, el, res in todo.values():   # mips first: the threads below only read
        for node, _ in viewtex.choose_views(context.bakes[asset], az, el)[0]:
            context.bakes[asset].mip(node, res)
    # the warp kernels release the GIL: synthesise textures on every core
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        syn = context.synthesis
        jobs = {key: pool.submit(viewtex.synthesize, context.bakes[asset], az, el, res, syn.samples, syn.warp,
                                 syn.iterations)
                for key, (asset, az, el, res) in todo.items()}
    # every texture this frame uses is taken (reused or made) before any is
    # remembered: remembering evicts the oldest, which may be one still to read
    frame_tex = {key: (jobs[key].result()[0], jobs[key].result()[2]) if key in todo
                 else context.bakes[asset].views[cached(key)] for key, (asset, *_) in textures.items()}
    for key, (asset, *_) in textures.items():
        context.bakes[asset].remember_view(cached(key), frame_tex[key])     # most recently used last
    stats["reused"] = len(textures) - len(todo)
    made = {}
    for key, (asset, az, el, _) in textures.items():
        tex, clamped = frame_tex[key]
        made[key] = tex
        if clamped:
            stats["clamped"] += 1
            bake = context.bakes[asset]
            if asset not in bake.warned:
                bake.warned.add(asset)
                context.warnings.append(f"{asset}: view (azimuth {az:.1f}, elevation {el:.1f}) lies outside "
                                        "the baked directions; clamped to the nearest baked cell")
    width, height, places = pack_atlas({k: v.shape[0] for k, v in made.items()})
    half = np.zeros((height, width, 5), np.float16)        # what the half-float file holds
    for key, tex in made.items():
        x, y = places[key]
        s = tex.shape[0]
        half[y:y + s, x:x + s, :4] = tex[..., :4]
        # depth in units of the billboard's half-width
        half[y:y + s, x:x + s, 4] = tex[..., 4] / np.float32(context.bakes[textures[key][0]].window / 2)
    bbs = billboard_quads(context, entries, textures, places, width, height, atlas)
    cards = cards if cards is not None else card_quads(context.scene, context.bakes)
    quads = [q for n, bb in enumerate(bbs) for q in (bb, *cards[n])]
    return Frame(frame, quads, half, len(made), int(sum(v.shape[0] ** 2 for v in made.values())), stats,
                 time.perf_counter() - t0)
