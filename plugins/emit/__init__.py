"""The emit stage (paper 3.2, 4): one frame's billboards and shadow cards as files.

What a frame's quads and view textures are is `sylva.method.billboards`
(`make`); this stage writes them, per frame F under the emit folder:
  <stem>.views.F.exr   the frame's view textures (R G B premultiplied, A, Z in
                       units of the billboard's half-width, + away from the camera)
  <stem>.emit.F.usda   /World/SylvaEmit: a Mesh quad per instance with
                       SylvaBillboardAPI (invisible when culled), a shadow card
                       per instance with SylvaShadowCardAPI (purpose guide, so
                       camera rays and viewers skip it), UsdPreviewSurface
                       materials reading the textures; values as time samples at F
                       so the layers stitch into value clips.
A frame whose two files are current (the hash of what they are made from, in
the layer) is not made again.

The method in the project's words: docs/method.md, sections 3 and 4.
"""
from __future__ import annotations

import hashlib
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva.io import imageio
from sylva.method.billboards import (  # noqa: F401  (the emit job and tests use them through the stage)
    ROOT, SHARE_DEGREES, Frame, FrameContext, QuadSpec, billboard_quads, card_quads, frame_needs, make, pack_atlas)

from .clips import stitch, topology_key  # noqa: F401  (the stage's clip set, for the emit job)

FORMAT_VERSION = 1


@dataclass
class EmitContext(FrameContext):
    emit_dir: Path | None = None
    stem: str = ""


@dataclass
class FrameResult:
    frame: float
    layer: Path
    atlas: Path
    emitted: bool
    visible: int = 0
    textures: int = 0
    reused: int = 0                  # textures taken from earlier frames
    culled: int = 0
    inside: int = 0
    clamped: int = 0
    texels: int = 0
    seconds: float = 0.0
    atlas_bytes: int = 0


def frame_paths(context: EmitContext, frame: float) -> tuple[Path, Path]:
    from sylva.io.framespec import expand

    d = Path(context.emit_dir)
    return d / expand(f"{context.stem}.emit.####.usda", frame), d / expand(f"{context.stem}.views.####.exr", frame)


def emit_hash(context: EmitContext, frame: float) -> str:
    h = hashlib.sha256()
    scene = context.scene
    for g in scene.prototypes:
        h.update(context.bakes[g.asset].content_hash.encode())
    for arr in (scene.camera.to_world, scene.instances.to_world, scene.instances.prototype,
                np.asarray([scene.camera.focal_length, scene.camera.h_aperture, scene.camera.v_aperture,
                            scene.camera.width, scene.camera.height, float(scene.camera.orthographic), frame,
                            context.lod, FORMAT_VERSION], np.float64)):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr(context.synthesis).encode())
    return h.hexdigest()


def is_current(layer_path: Path, atlas_path: Path, digest: str) -> bool:
    from sylva.io.bakecache import open_layer, sha256_file

    layer = open_layer(layer_path) if atlas_path.is_file() else None
    if layer is None:
        return False
    data = dict(layer.customLayerData)
    return data.get("sylva:emitHash") == digest and data.get("sylva:atlasSha256") == sha256_file(atlas_path)


def run(context: EmitContext, task: float) -> FrameResult:
    """Emit frame `task` (a time code) unless its outputs are current: the
    frame's view atlas and its layer of billboards and cards, as files."""
    frame = float(task)
    layer_path, atlas_path = frame_paths(context, frame)
    digest = emit_hash(context, frame)
    if is_current(layer_path, atlas_path, digest):
        return FrameResult(frame, layer_path, atlas_path, False, atlas_bytes=atlas_path.stat().st_size)
    t0 = time.perf_counter()
    made = make(context, frame, str(atlas_path))
    Path(context.emit_dir).mkdir(parents=True, exist_ok=True)
    from . import layer as frame_layer

    # OpenImageIO compresses and writes the atlas without the GIL while the frame
    # layer is authored; the layer is saved only once the atlas is on disk (it
    # records the atlas's hash), so a failed write leaves neither
    with ThreadPoolExecutor(max_workers=1) as io:
        written = io.submit(imageio.write_exr_pixels, atlas_path, made.atlas, "RGBAZ",
                            {"frame": frame, "textures": made.textures}, half=True)
        frame_layer.write(context, frame, layer_path, atlas_path, made.quads, digest, atlas_written=written.result)
    stats = made.stats
    return FrameResult(frame, layer_path, atlas_path, True,
                       visible=sum(q.visible for q in made.quads if q.kind == "billboard"),
                       textures=made.textures, reused=stats["reused"], culled=stats["culled"], inside=stats["inside"],
                       clamped=stats["clamped"], texels=made.texels, seconds=time.perf_counter() - t0,
                       atlas_bytes=atlas_path.stat().st_size)
