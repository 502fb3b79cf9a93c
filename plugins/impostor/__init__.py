"""The impostor render delegate (`--method impostor`, the default), PAPER.md 3.3.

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
delegate, so the two images compare pixel for pixel.

==========  =======  ============================================================
setting     default  meaning
==========  =======  ============================================================
depth_sort  True     composite texels by their own depth; False sorts whole
                     billboards by quad distance (plain billboard sorting)
==========  =======  ============================================================

Example::

    scene = scene_index.read_scene(stage_with_emit_layers, 1)
    aovs = registry.load("impostor", "delegate").render(scene)
"""
from __future__ import annotations

import hashlib
import math
import time

import numpy as np

from sylva import imageio
from sylva.errors import InputError
from sylva.kernels import bvh, shadowmap
from sylva.kernels.impostor import render_impostors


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


_MAPS: dict = {}     # the last frames' deep shadow maps: the cards face a fixed sun, so frames share them


def _shadow_map(direction, cards, card_textures, tex_args):
    """The cards' deep shadow map, cached by everything it depends on (cards,
    their texture files as written, the direction)."""
    h = hashlib.sha256(np.asarray(direction, np.float64).tobytes())
    for a in cards[:5] + cards[6:]:
        h.update(np.ascontiguousarray(a).tobytes())
    for p in card_textures:
        h.update(repr(imageio.texture_key(p)).encode())     # the file as written (path, mtime, size)
    key = h.hexdigest()
    if key not in _MAPS:
        if len(_MAPS) >= 4:
            _MAPS.pop(next(iter(_MAPS)))
        _MAPS[key] = shadowmap.build(direction, *cards, *tex_args, _map_texel(cards, tex_args[2]))
    return _MAPS[key]


def render(scene, settings: dict | None = None, progress=None) -> dict:
    """AOVs of one frame: color (H, W, 3) linear, alpha (H, W), depth (H, W)."""
    s = {"depth_sort": True, **(settings or {})}
    t0 = time.perf_counter()
    # every instance has shadow cards in an emitted frame, even when its billboard is culled
    if len(scene.instances) and not scene.shadow_cards:
        raise InputError("impostor delegate: the scene has trees but no emitted billboards "
                         "(run `sylva emit`, or `sylva render`, which runs it)")
    paths = sorted({q.texture for q in (*scene.billboards, *scene.shadow_cards)})
    textures = [imageio.texture(p) for p in paths]
    tex_index = {p: i for i, p in enumerate(paths)}
    sizes = [t.size for t in textures]
    tex = np.concatenate([t.ravel() for t in textures]) if textures else np.zeros(1, np.float32)
    tex_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if textures else np.zeros(1, np.int64)
    tex_w = np.array([t.shape[1] for t in textures] or [1], np.int64)
    tex_h = np.array([t.shape[0] for t in textures] or [1], np.int64)
    tex_ch = np.array([t.shape[2] for t in textures] or [1], np.int64)
    bb, bb_dscale, bb_tree = _pack_quads(scene.billboards, tex_index)
    # cards facing the sun shadow sun rays; cards facing up (sky cards) the sky
    up = np.array([0.0, 0.0, 1.0])
    sun = np.asarray(scene.sun.direction, np.float64)
    sky_cards = [q for q in scene.shadow_cards if q.normal @ up > q.normal @ sun + 1e-9]
    sun_cards = [q for q in scene.shadow_cards if not q.normal @ up > q.normal @ sun + 1e-9]
    sc = _pack_quads(sun_cards, tex_index, with_tree=False)[0]   # read through shadow maps, not a BVH
    kc = _pack_quads(sky_cards, tex_index, with_tree=False)[0]
    tex_args = (tex, tex_off, tex_w, tex_h, tex_ch)
    sun_map = _shadow_map(sun, sc, [paths[k] for k in sc[5]], tex_args)
    sky_map = _shadow_map(up, kc, [paths[k] for k in kc[5]], tex_args)
    from sylva.plugins.volume import _meshes

    tris, tri_mesh, mesh_color = _meshes(scene)
    cam = scene.camera
    W, H = cam.width, cam.height
    rgb = np.zeros((H, W, 3), np.float32)
    alpha = np.zeros((H, W), np.float32)
    depth = np.zeros((H, W), np.float32)
    t_prep = time.perf_counter() - t0
    t1 = time.perf_counter()
    render_impostors(cam.to_world, cam.orthographic, cam.focal_length, cam.h_aperture, cam.v_aperture,
                     cam.h_offset, cam.v_offset, cam.near, cam.far, W, H, bool(s["depth_sort"]),
                     *bb, bb_dscale, *bb_tree[:2], *bb_tree[2:],
                     *sun_map, *sky_map, *tex_args, tris, tri_mesh, mesh_color,
                     np.asarray(scene.sun.direction, np.float64), np.asarray(scene.sun.radiance, np.float64),
                     np.asarray(scene.sky, np.float64), np.asarray(scene.sky, np.float64), rgb, alpha, depth)
    if progress is not None:
        progress(1.0)
    return {"color": rgb, "alpha": alpha, "depth": depth,
            "stats": {"prepare_seconds": t_prep, "render_seconds": time.perf_counter() - t1,
                      "billboards": len(scene.billboards)}}
