"""One render job over a shot, in memory: the impostor render path.

As a Hydra scene-index filter adds prims at render time without writing
files, `Shot` hands each frame's billboards, cards and view textures from the
emit straight to the impostor delegate as records. Per shot, once: the stage
is opened (with the bake overlay in its session layer), the static part of the
scene (prototypes, instances, meshes, lights, settings) is read, the bakes are
loaded and checked, and the shadow and sky cards with their deep shadow maps
(they face fixed lights) are built. Per frame only what is animated is read:
the camera, or the whole scene when anything but the camera has time samples.

Modes (`sylva:forest:impostorMode`, `--impostor-mode`):
  paper   the paper's per-frame view textures (paper 3.2: four baked views
          warped by depth and blended), in memory, on billboards
  blend   per-pixel view blending at render time (kernels/blend.py): no
          per-frame texture at all

Nothing per frame is written unless `write_emit` is set, which writes exactly
what `sylva emit` writes (frame layers, view atlases, value clips), for
usdview and other renderers.

The render job's session over it: session.py. The method in the project's
words: docs/method.md, section 6.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sylva import registry
from sylva.errors import InputError
from sylva.method import billboards as bb_lib, viewblend
from sylva.scene import scene_index

def forest_mode(scene) -> str:
    """The impostor mode of the scene's forest: its authored sylva:forest:impostorMode,
    else the schema's fallback (the impostor delegate's `mode` setting)."""
    from . import SETTINGS

    return SETTINGS.resolve(forest={"impostorMode": scene.forest.get("impostorMode")})["mode"]


def _records(pairs) -> tuple:
    """The card records of (shadow, sky) QuadSpec pairs: every shadow card, then every sky card."""
    return tuple(q.record() for kind in ("shadow", "sky") for pair in pairs for q in pair if q.kind == kind)


class Shot:
    """The state a render job keeps across the frames of one shot.

    stage_path: the shot; bake_dir: a current bake of it (`sylva bake`);
    emit_dir: where `write_emit` writes; camera, resolution, settings: as
    `sylva render` takes them; lod_target: texels per pixel (None: the
    forest's); mode: paper or blend (None: the forest's impostorMode);
    delegate_settings: more settings for the impostor delegate (e.g.
    iterations), checked there; auto: the auto method, a function of the
    first frame's scene giving its request (method/auto.Request)."""

    def __init__(self, stage_path, bake_dir: Path, *, emit_dir: Path | None = None, camera=None, resolution=None,
                 settings=None, lod_target=None, mode=None, write_emit=False, say=print, stage=None,
                 delegate_settings: dict | None = None, auto=None, cache=None):
        from sylva.jobs import emit as emit_mod

        if lod_target is not None and not lod_target > 0:
            raise InputError(f"--lod-target {lod_target}: must be positive (texels per screen pixel)")
        if mode is not None:
            from . import SETTINGS

            SETTINGS["mode"].value(mode, "--impostor-mode")
        self.stage_path, self.bake_dir = str(stage_path), Path(bake_dir)
        self.emit_dir = Path(emit_dir) if emit_dir else emit_mod.default_emit_dir(stage_path)
        self.camera, self.resolution, self.settings = camera, resolution, settings
        self.write_emit, self.say = write_emit, say
        t0 = time.perf_counter()
        self.stage = stage if stage is not None else emit_mod.open_with_bake(stage_path, self.bake_dir)
        self.delegate = registry.load("impostor", "delegate")
        # emitted prims (a shot that sublayers its emit clips) are replaced from memory, not read
        self.varying = {p for p in scene_index.time_varying_prims(self.stage)
                        if not p.startswith(bb_lib.ROOT)}
        self.last_scene = None         # the scene of the frame rendered last
        self._static = None            # the scene of the first frame, whose static part later frames share
        self._cards = self._card_records = self._card_textures = None
        self._sun_cards = None         # per other sun (its light pass): (card pairs, card records)
        self.bake_cache: dict = {}     # (asset, content hash) -> viewtex.BakedTree
        self._emit_cache: dict = {}    # the same, for --write-emit in the blend mode
        # the delegate's per-shot cache (shadow maps, card textures, packed tiles); the ground's
        # sky maps are also kept in the bake folder, for the shot's other jobs (farm chunks)
        # (sylva.cache.Cache: the job's, under its memory budget, else one of the shot's own)
        from sylva.cache import Cache

        self.cache = cache if cache is not None else Cache()
        self.cache.folder = self.bake_dir
        self.mode = mode
        self.delegate_settings = dict(delegate_settings or {})
        checked = self.delegate.settings_of(self.delegate_settings)   # unknown or bad settings fail before any frame
        self.synthesis = self.delegate.synthesis(checked)             # the paper mode's view textures
        self.lod_target = lod_target
        # the auto method: a function of the first frame's scene giving its request (method/auto.Request),
        # which keeps the forms of the frame before across the shot
        self._auto_of, self.auto = auto, None
        self.open_seconds = time.perf_counter() - t0

    def camera_only(self, camera_path: str) -> bool:
        """True when nothing but the camera prim has time samples."""
        return self.varying <= {camera_path}

    def scene(self, frame: float):
        """The frame's scene records: the static part read once, the camera per frame."""
        if self._static is not None and self.camera_only(self._static.camera.path):
            cam = scene_index.read_cameras(self.stage, [frame], camera=self.camera, resolution=self.resolution,
                                           settings=self.settings)[0]
            return replace(self._static, time=float(frame), camera=cam)
        scene = scene_index.read_scene(self.stage, frame, camera=self.camera, resolution=self.resolution,
                                       settings=self.settings)
        scene = replace(scene, billboards=(), shadow_cards=())   # emitted prims come from memory, not the stage
        if self._static is None or not self.camera_only(scene.camera.path):
            self._cards = self._sun_cards = None       # instances, sun or bakes may have changed
        self._static = scene
        return scene

    def mode_of(self, scene) -> str:
        if self._auto_of is not None:
            return "blend"         # the auto method draws its impostors in the blend mode
        return self.mode or forest_mode(scene)

    def _view_textures(self, scene, bakes, frame: float, name: str, cards):
        """The paper mode's view textures of a frame (the emit's make, in memory): (made, its context)."""
        context = bb_lib.FrameContext(scene=scene, bakes=bakes, lod_target=self.lod_target,
                                      synthesis=self.synthesis)
        return bb_lib.make(context, frame, name, cards=cards), context

    def _light_passes(self, scene, mode: str, frame: float) -> tuple:
        """Per other DistantLight direction (scene.other_suns) the frame lit by it
        alone, as the impostor delegate adds it: the trees as the bake lit them
        by that light (the bakes' `suns`), each tree's shadow card facing it,
        no dome; in the paper mode the billboards' view textures made from
        those bakes. () when a bake holds no such light (the delegate then
        notes the suns it leaves out)."""
        suns = scene.other_suns
        kept = [scene.bakes[g.asset] for g in scene.prototypes]
        if not suns or any(len(b.suns) != len(suns) for b in kept):
            return ()
        if self._sun_cards is None:
            self._sun_cards = []
            for sun in suns:
                pairs = bb_lib.card_quads(replace(scene, sun=sun), scene.bakes)
                self._sun_cards.append((pairs, _records(pairs)))
        out = []
        for k, sun in enumerate(suns):
            lit = replace(scene, sun=sun, other_suns=(), local_lights=(), sky=np.zeros(3), dome=None,
                          bakes={a: b.suns[k] for a, b in scene.bakes.items()},
                          shadow_cards=self._sun_cards[k][1])
            if mode == "paper":
                name = f"memory:{Path(self.stage_path).stem}.sun{k + 1}.views.{frame:g}"
                made, _ = self._view_textures(lit, lit.bakes, frame, name, self._sun_cards[k][0])
                billboards, _, atlas = made.records(name)
                lit = replace(lit, billboards=billboards, textures={**scene.textures, **atlas})
            out.append(lit)
        return tuple(out)

    def render(self, frame: float, progress=None, deep: int = 0) -> tuple[dict, dict]:
        """(AOVs, timings in seconds) of one frame; deep > 0: also its deep samples (at most
        `deep` a pixel, see the impostor delegate)."""
        from sylva.jobs import emit as emit_mod

        timings = {}
        t0 = time.perf_counter()
        scene = self.scene(frame)
        timings["scene_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        mode = self.mode_of(scene)
        # the blend mode keeps each tile as its stored levels (half floats, cut to what is not
        # zero), made as the tile is read: the float tiles of the bakes are never in memory at once
        bakes = emit_mod.load_bakes(scene, self.bake_cache,
                                    each_tile=viewblend.tile_levels if mode == "blend" else None)
        authored = scene.forest.get("lodTarget")
        lod = float(self.lod_target if self.lod_target is not None else 1.0 if authored is None else authored)
        if not (math.isfinite(lod) and lod > 0):
            raise InputError(f"sylva:forest:lodTarget {lod:g}: texels per screen pixel, positive and finite")
        if self._cards is None:
            self._cards = bb_lib.card_quads(scene, bakes)
            self._card_records = _records(self._cards)
        # the cards' textures, the same arrays every frame of the same bakes (the delegate
        # then keeps the cards' shadow map without going over the cards again)
        kept = {g.asset: bakes[g.asset] for g in scene.prototypes}
        if self._card_textures is None or any(self._card_textures[0].get(a) is not b for a, b in kept.items()):
            self._card_textures = (kept, {k: v for b in kept.values() for k, v in (
                (str(b.shadow_path), b.shadow[..., None]), (str(b.sky_path), b.sky_shadow[..., None]))})
        textures = dict(self._card_textures[1])
        timings["bake_load_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if self.write_emit:
            # the files come from the paper mode's synthesis, which needs the bakes' float tiles: the
            # blend mode packs and releases its own, so the writer keeps a cache of its own
            emit_mod.emit(self.stage_path, f"{frame:g}", bake_dir=self.bake_dir, emit_dir=self.emit_dir,
                          camera=self.camera, resolution=self.resolution, settings=self.settings,
                          out=lambda m: self.say(f"emit: {m}"), lod_target=self.lod_target, synthesis=self.synthesis,
                          bake_cache=self.bake_cache if mode == "paper" else self._emit_cache, stage=self.stage)
        timings["write_emit_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        billboards, inside = (), 0
        if mode == "paper":
            name = f"memory:{Path(self.stage_path).stem}.views.{frame:g}"
            made, context = self._view_textures(scene, bakes, frame, name, self._cards)
            billboards, _, atlas = made.records(name)
            inside = made.stats["inside"]
            timings.update(view_textures=made.textures, view_textures_reused=made.stats["reused"],
                           view_texels=made.texels)
            textures.update(atlas)
            for w in context.warnings:
                self.say(f"emit: warning: {w}")
        timings["synthesis_seconds"] = time.perf_counter() - t0
        self.last_scene = scene            # what the caller writes in the frame's header
        frame_scene = replace(scene, billboards=billboards, shadow_cards=self._card_records, textures=textures,
                              bakes=bakes)
        t0 = time.perf_counter()
        frame_scene = replace(frame_scene, sun_passes=self._light_passes(frame_scene, mode, frame))
        timings["synthesis_seconds"] += time.perf_counter() - t0
        extra = {}
        if self._auto_of is not None:
            if self.auto is None:
                self.auto = self._auto_of(scene)
            extra["auto"] = self.auto
        aovs = self.delegate.render(frame_scene, {**self.delegate_settings, "mode": mode, "lod": lod}, progress,
                                    cache=self.cache, deep=deep, **extra)
        stats = aovs.get("stats", {})
        inside = stats.get("inside", inside)
        if inside:
            aovs["notes"] = tuple(aovs.get("notes", ())) + (f"{inside} tree(s) with the camera inside not drawn (an impostor cannot stand "
                             "for a tree around the camera; --method volume draws it)",)
        timings.update({k: v for k, v in stats.items() if k.endswith("seconds")})
        return aovs, timings
