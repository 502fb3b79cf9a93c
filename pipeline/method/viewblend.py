"""The `blend` impostor mode's data: baked tiles packed for per-pixel view
blending (kernels/blend.py), and each frame's per-instance LOD and culling.

Packed once per shot (`pack`): every baked tile of every prototype with its
mip chain in one flat array of half floats (the BakedTree's float tiles are
released as they are packed, so nothing is held twice), each level cut to the
rectangle around its non-zero texels (a tree fills about a fifth of its
square tile: the rest is zeros, which the kernel knows without storing them), a table from (prototype, azimuth
cell, elevation cell) to the tile, each tile's basis (rows back, right, up of
its direction) and the instances' world-to-local transforms, bounding spheres
and a BVH over them. Per frame (`frame_instances`): which instances are drawn
(in the view frustum, camera not inside) and at which mip level: the coarsest
whose texels are still no larger than 1 / lodTarget screen pixels at the
tree's distance (paper 4: P' = P / P_s). Angles in degrees, lengths in
world units unless said.

The method in the project's words: docs/method.md, section 3 (the blend mode).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva.kernels import bvh
from sylva.method import viewtex
from sylva.method.demand import frustum_visible


@dataclass
class Packed:
    tex: np.ndarray            # flat uint16 (half-float bits): every level of every tile, its rectangle (h, w, 8)
    proto_grid: np.ndarray     # (P, 7) az step, el step, n_az, n_el, lowest and highest baked elevation, layout
    #                            (0 azel, 1 octahedral: n_az = n_el nodes a side, the elevations unused)
    proto_centre: np.ndarray   # (P, 3) the tiles' centre, prototype-local
    proto_window: np.ndarray   # (P,) the tiles' width, prototype-local
    proto_resolution: np.ndarray   # (P,) texels across a level-0 tile
    proto_levels: np.ndarray   # (P,) mip levels of the prototype's tiles
    node_off: np.ndarray       # (P,) offset of a prototype's (n_az x n_el) block in node_slot
    node_slot: np.ndarray      # tile index per (prototype, i, j); -1 where not baked
    slot_basis: np.ndarray     # (S, 3, 3) rows back, right, up (prototype-local)
    slot_off: np.ndarray       # (S, L) offset of each level in tex
    slot_res: np.ndarray       # (S, L) texels across each level; 0 past the chain
    slot_rect: np.ndarray      # (S, L, 4) x0, y0, w, h: the stored rectangle of each level (kernels/blend._footprint)
    proto_box: np.ndarray      # (P, 6) the density's support box, prototype-local (lo xyz, hi xyz)
    inst_proto: np.ndarray     # (N,) prototype per instance
    inst_w2l: np.ndarray       # (N, 3, 4) world to prototype-local
    inst_centre: np.ndarray    # (N, 3) bounding sphere of the density's support, world
    inst_radius: np.ndarray    # (N,)
    inst_window: np.ndarray    # (N,) the window's width in world units (largest axis scale)
    inst_local_box: np.ndarray  # (N, 2, 3) the prototype's grid box, local: the camera inside it drops the tree
    tree: tuple                # BVH over the spheres' boxes


def pack(scene, bakes: dict, reuse: Packed | None = None) -> Packed:
    """Pack the scene's prototypes' bakes (asset -> viewtex.BakedTree) and
    instances; with `reuse` (a Packed of the same bakes), only the instances."""
    protos = scene.prototypes
    if reuse is not None:
        return _with_instances(scene, reuse.tex, reuse.proto_grid, reuse.proto_centre, reuse.proto_window,
                               reuse.proto_resolution, reuse.proto_levels, reuse.node_off, reuse.node_slot,
                               reuse.slot_basis, reuse.slot_off, reuse.slot_res, reuse.slot_rect)
    grids, centres, windows, resolutions, offsets = [], [], [], [], []
    slots = []           # (prototype, node)
    table = []
    for p, g in enumerate(protos):
        b = bakes[g.asset]
        grid = b.grid
        n_az, n_el = grid.n_az, grid.n_el
        rows = sorted({j for _, j in b.tiles})
        if grid.octahedral:
            grids.append((0.0, 0.0, n_az, n_el, -90.0, 90.0, 1.0))
        else:
            grids.append((b.az_step, b.el_step, n_az, n_el, -90.0 + rows[0] * b.el_step if rows else -90.0,
                          -90.0 + rows[-1] * b.el_step if rows else 90.0, 0.0))
        centres.append(b.centre)
        windows.append(b.window)
        resolutions.append(b.resolution)
        block = np.full(n_az * n_el, -1, np.int32)
        for node in sorted(b.tiles):
            block[node[0] * n_el + node[1]] = len(slots)
            slots.append((p, node))
        offsets.append(sum(len(t) for t in table))
        table.append(block)
    # each tile's stored levels: made as the bake was read (the shot's bakes) or
    # here, the bake's float tile let go at once, so no tile is held twice
    levels = []
    for p, node in slots:
        b = bakes[protos[p].asset]
        if node in b.cut:
            levels.append(b.cut.pop(node))
        else:
            levels.append(tile_levels(b.tiles[node]))
            b.tiles[node] = None          # taken over by the packed array (BakedTree.released)
            b.mips.pop(node, None)
    depth = max((len(c) for c in levels), default=1)
    slot_off = np.zeros((len(slots), depth), np.int64)
    slot_res = np.zeros((len(slots), depth), np.int64)
    slot_rect = np.zeros((len(slots), depth, 4), np.int64)
    total = 0
    for s, chain in enumerate(levels):
        for lev, (bits, rect, r) in enumerate(chain):
            slot_off[s, lev], slot_res[s, lev], slot_rect[s, lev] = total, r, rect
            total += bits.size
    tex = np.empty(max(total, 1), np.uint16)
    basis = np.zeros((len(slots), 3, 3))
    for s, (p, node) in enumerate(slots):
        b = bakes[protos[p].asset]
        for lev, (bits, _, _) in enumerate(levels[s]):
            tex[slot_off[s, lev]:slot_off[s, lev] + bits.size] = bits
        basis[s] = viewtex.view_frame(*b.grid.node_direction(*node)).T
    n_levels = [max((len(levels[s]) for s, (q, _) in enumerate(slots) if q == p), default=1)
                for p in range(len(protos))]
    del levels
    for b in {id(bakes[g.asset]): bakes[g.asset] for g in protos}.values():
        b.released = True
    _trim_heap()
    return _with_instances(scene, tex, np.asarray(grids, np.float64).reshape(-1, 7),
                           np.asarray(centres, np.float64).reshape(-1, 3), np.asarray(windows, np.float64),
                           np.asarray(resolutions, np.int64), np.asarray(n_levels, np.int64),
                           np.asarray(offsets, np.int64), np.concatenate(table) if table else np.zeros(1, np.int32),
                           basis, slot_off, slot_res, slot_rect)


CHANNELS = 8     # a stored texel: premultiplied colour, opacity, depth, and the colour's dome share (kernels/blend)


def tile_levels(tile: np.ndarray) -> list:
    """What the blend mode keeps of an (r, r, 8) tile (R G B A Z and the
    dome's share of R G B; an (r, r, 5) tile has no share known: 0): its
    level 0 as half floats and the mip chain made from that
    (viewtex.mip_chain, the dome's share box-filtered as the colour is), each
    level cut to stored_rect: a list of (flat uint16 bits, (x0, y0, w, h), r) per level."""
    tile = np.asarray(tile)
    if tile.shape[2] < 8:
        tile = np.concatenate([tile[..., :5], np.zeros(tile.shape[:2] + (3,), np.float32)], axis=2)
    bits = np.ascontiguousarray(tile[..., :8]).astype(np.float16).view(np.uint16)   # level 0 as stored
    values = HALF[bits]                                    # what those half floats hold
    chain = viewtex.mip_chain(np.ascontiguousarray(values[..., :5]))
    share = values[..., 5:8]
    out = [_cut(bits)]
    for level in chain[1:]:
        # the 2 x 2 boxes' mean, summed in this order (as mean(axis=(1, 3)) sums them)
        share = (share[0::2, 0::2] + share[0::2, 1::2] + share[1::2, 0::2] + share[1::2, 1::2]) / np.float32(4)
        out.append(_cut(np.concatenate([level, share], axis=2).astype(np.float16).view(np.uint16)))
    return out


def _cut(bits: np.ndarray) -> tuple:
    x0, y0, w, h = stored_rect(bits)
    return np.ascontiguousarray(bits[y0:y0 + h, x0:x0 + w]).ravel(), (x0, y0, w, h), bits.shape[0]


LEVELS_VERSION = 2     # 2: eight channels a texel (CHANNELS)


def levels_paths(atlas: Path) -> tuple[Path, Path]:
    """The blend mode's stored levels kept beside a bake's atlas: (<asset>.levels.npy, its .json index)."""
    stem = Path(atlas).name.replace(".atlas.exr", "")
    return Path(atlas).with_name(f"{stem}.levels.npy"), Path(atlas).with_name(f"{stem}.levels.json")


def load_levels(atlas: Path, shadow: Path, sky: Path, atlas_sha256: str) -> viewtex.BakedTree:
    """A bake as the blend mode keeps it (tile_levels of every tile), from the
    arrays kept beside its atlas when they were made from this atlas (its
    SHA-256 and content hash, recorded in the index, and the array's own
    SHA-256), mapped from the file without decoding. Otherwise decoded from
    the atlas and kept for the next process (best effort: a read-only bake
    folder is read every time). An index or array that does not parse, or is
    stale, is made again from the atlas: it never stops a render."""
    npy, index = levels_paths(atlas)
    tree = _mapped_levels(atlas, shadow, sky, npy, index, atlas_sha256)
    if tree is not None:
        return tree
    tree = viewtex.load_bake(atlas, shadow, sky, each_tile=tile_levels)
    try:
        _save_levels(tree.atlas_path, tree.cut, tree.content_hash, npy, index, atlas_sha256)
    except (OSError, TypeError, ValueError):       # not writable here, or a header JSON cannot hold
        pass
    return tree


def _mapped_levels(atlas, shadow, sky, npy: Path, index: Path, atlas_sha256: str):
    import json

    from sylva.io.bakecache import sha256_file

    try:
        meta = json.loads(index.read_text())
        if (meta.get("version") != LEVELS_VERSION or meta.get("atlasSha256") != atlas_sha256
                or sha256_file(npy) != meta.get("levelsSha256")):
            return None
        bits = np.load(npy, mmap_mode="r")
        if bits.dtype != np.uint16 or bits.ndim != 1 or bits.shape[0] != meta["texels"]:
            return None
        cut = {}
        for node, chain in zip(meta["cells"], meta["levels"]):
            cut[tuple(node)] = [(bits[off:off + w * h * CHANNELS], (x0, y0, w, h), r)
                               for off, x0, y0, w, h, r in chain]
        attrs = meta["atlas"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    tiles = dict.fromkeys(cut)
    return viewtex.bake_of(atlas, attrs, tiles, cut, shadow, sky, released=True)


def make_levels(atlas: Path, tiles, content_hash: str) -> None:
    """Keep the blend mode's levels beside an atlas just written (the bake
    makes them, so no render process decodes its atlases): tiles, (node,
    (r, r, 8) float tile) in the atlas's order, the values it was written
    from (tile_levels rounds them to half floats as the file holds them)."""
    from sylva.io.bakecache import sha256_file

    npy, index = levels_paths(atlas)
    cut = {tuple(node): tile_levels(tile) for node, tile in tiles}
    _save_levels(Path(atlas), cut, content_hash, npy, index, sha256_file(atlas))


def _save_levels(atlas_path: Path, cut: dict, content_hash: str, npy: Path, index: Path, atlas_sha256: str) -> None:
    import json

    import OpenImageIO as oiio

    from sylva.io import files
    from sylva.io.bakecache import sha256_file

    inp = oiio.ImageInput.open(str(atlas_path))       # the header only: what load_bake parsed
    if inp is None:
        return
    try:
        attrs = {a.name: a.value for a in inp.spec().extra_attribs if a.name in viewtex.ATLAS_KEYS}
    finally:
        inp.close()
    cells, chains, parts, total = [], [], [], 0
    for node, chain in cut.items():
        cells.append(list(node))
        row = []
        for bits, (x0, y0, w, h), r in chain:
            row.append([total, int(x0), int(y0), int(w), int(h), int(r)])
            parts.append(bits)
            total += bits.size
        chains.append(row)
    with files.replacing(npy) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.concatenate(parts) if parts else np.zeros(0, np.uint16))
    meta = {"version": LEVELS_VERSION, "atlasSha256": atlas_sha256, "levelsSha256": sha256_file(npy),
            "contentHash": content_hash, "texels": total, "atlas": attrs, "cells": cells, "levels": chains}
    files.write_text(index, json.dumps(meta, separators=(",", ":")))


def stored_rect(bits: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) of the part of an (r, r, C) tile (half-float bits) that
    is stored: the box of its texels with any non-zero channel, grown by one
    texel of zeros on each side within the tile, so that bilinear reads
    clamped to it equal reads of the whole tile (kernels/blend._footprint).
    A tile of zeros keeps a 2 x 2 corner of zeros (1 x 1 when r is 1)."""
    r = bits.shape[0]
    nonzero = (bits & 0x7FFF).any(axis=2)        # -0.0 is a zero too
    rows, cols = np.flatnonzero(nonzero.any(axis=1)), np.flatnonzero(nonzero.any(axis=0))
    if not len(rows):
        return 0, 0, min(2, r), min(2, r)
    y0, y1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 1, r - 1)
    x0, x1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 1, r - 1)
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


HALF = np.arange(2 ** 16, dtype=np.uint16).view(np.float16).astype(np.float32)   # half bits -> value


def _trim_heap() -> None:
    """Give the freed float tiles back to the system (glibc keeps freed heap
    memory otherwise, so the process would stay as large as both copies)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _with_instances(scene, tex, proto_grid, proto_centre, proto_window, proto_resolution, proto_levels, node_off,
                    node_slot, slot_basis, slot_off, slot_res, slot_rect) -> Packed:
    protos = scene.prototypes
    inst = scene.instances
    m = inst.to_world
    lin = m[:, :3, :3]
    scale = np.linalg.norm(lin, axis=1).max(axis=1)            # largest axis scale per instance
    p_idx = np.asarray(inst.prototype, np.int64)
    win = proto_window[p_idx] * scale if len(p_idx) else np.zeros(0)
    support, centre, radius = instance_spheres(scene)
    w2l = np.linalg.inv(m)[:, :3, :] if len(m) else np.zeros((0, 3, 4))
    boxes = np.array([np.stack(protos[p].local_box) for p in p_idx]).reshape(-1, 2, 3)
    tree = bvh.build(centre - radius[:, None], centre + radius[:, None]) if len(p_idx) else \
        bvh.build(np.full((1, 3), 1e30), np.full((1, 3), 1e30))
    return Packed(tex, proto_grid, proto_centre, proto_window, proto_resolution, proto_levels, node_off, node_slot,
                  slot_basis, slot_off, slot_res, slot_rect, support, p_idx.astype(np.int64), np.ascontiguousarray(w2l), centre, radius,
                  win, boxes, tree)


def instance_spheres(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(each prototype's density support box, local (P, 6); each instance's
    bounding sphere centre (N, 3) and radius (N,), world): rays are culled and
    binned by the sphere around the density's support (one point beyond its
    non-zero values), and the auto method's error model measures distance in
    its radii."""
    m = scene.instances.to_world
    lin = m[:, :3, :3]
    scale = np.linalg.norm(lin, axis=1).max(axis=1)            # largest axis scale per instance
    p_idx = np.asarray(scene.instances.prototype, np.int64)
    support = np.asarray([_support_local(g) for g in scene.prototypes], np.float64).reshape(-1, 6)
    s_centre = 0.5 * (support[:, :3] + support[:, 3:])
    s_radius = 0.5 * np.linalg.norm(support[:, 3:] - support[:, :3], axis=1)
    centre = np.einsum("nij,nj->ni", lin, s_centre[p_idx]) + m[:, :3, 3] if len(p_idx) else np.zeros((0, 3))
    radius = s_radius[p_idx] * scale if len(p_idx) else np.zeros(0)
    return support, centre, radius


def _support_local(grids) -> np.ndarray:
    """A prototype's density support box, local: (lo xyz, hi xyz)."""
    from sylva.method.packing import support_box

    box = support_box(grids.density)
    return np.concatenate([np.asarray(grids.origin) + box[:3] * np.asarray(grids.spacing),
                           np.asarray(grids.origin) + box[3:] * np.asarray(grids.spacing)])


def visibility(packed: Packed, cam) -> tuple[np.ndarray, np.ndarray]:
    """(in the view frustum, the camera inside the tree's grid box) per instance."""
    visible = frustum_visible(cam, packed.inst_centre, packed.inst_radius)
    local_eye = np.einsum("nij,j->ni", packed.inst_w2l[:, :, :3], cam.position) + packed.inst_w2l[:, :, 3]
    inside = np.all((local_eye >= packed.inst_local_box[:, 0]) & (local_eye <= packed.inst_local_box[:, 1]), axis=1)
    return visible, inside & (not cam.orthographic)


def frame_instances(packed: Packed, cam, lod: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """(drawn (N,) uint8, mip level (N,) int64, counts) for this camera.

    Culled: outside the view frustum, or the camera inside the tree's grid box
    (an impostor cannot stand for a tree around the camera; the volume method
    can). The level is the coarsest whose texels cover at most 1 / lod pixels."""
    n = len(packed.inst_proto)
    if not n:
        return np.zeros(0, np.uint8), np.zeros(0, np.int64), {"culled": 0, "inside": 0, "drawn": 0}
    visible, inside = visibility(packed, cam)
    eye = cam.position
    drawn = visible & ~inside
    if cam.orthographic:
        pixel = np.full(n, cam.h_aperture / cam.width)
    else:
        dist = np.linalg.norm(packed.inst_centre - eye, axis=1)
        pixel = np.maximum(dist, 1e-6) / (cam.focal_length / cam.h_aperture * cam.width)
    want = np.maximum(packed.inst_window / pixel * np.asarray(lod, np.float64), 1.0)   # texels across the tile
    res = packed.proto_resolution[packed.inst_proto].astype(np.float64)
    level = np.floor(np.log2(np.maximum(res / want, 1.0))).astype(np.int64)
    level = np.minimum(level, packed.proto_levels[packed.inst_proto] - 1)
    return (drawn.astype(np.uint8), np.maximum(level, 0),
            {"culled": int((~visible).sum()), "inside": int((visible & inside).sum()), "drawn": int(drawn.sum())})


def unbaked_views(packed: Packed, cam, weights: int) -> np.ndarray:
    """Per instance (N,) bool: a view it blends from the direction of its
    centre to the eye was not baked (a bake for the auto method holds only the
    views its impostors were planned to ask for). Perspective cameras only."""
    from sylva.kernels.blend import instance_views

    n = len(packed.inst_proto)
    if cam.orthographic or not n:
        return np.zeros(n, bool)
    out = np.zeros((n, 16))
    clamped = np.zeros(n, np.uint8)
    instance_views(np.asarray(cam.position, np.float64), packed.inst_proto, packed.inst_w2l,
                   np.zeros(n, np.int64), packed.proto_grid, packed.proto_centre, packed.node_off, packed.node_slot,
                   packed.slot_res, weights, out, clamped)
    return ((out[:, 12:16] > 0.0) & (out[:, 0:4] < 0.0)).any(axis=1)


def frame_views(packed: Packed, cam, level: np.ndarray, views: str, cells: float, weights: int) -> tuple:
    """(per_ray (N,) uint8, views (N, 16), clamped (N,) uint8) for the frame:
    which instances blend the baked views by each ray's own direction and,
    for the others, their views from the tree's direction to the eye
    (kernels/blend.instance_views). views: "ray" (every tree per ray), "tree"
    (every tree one set) or "auto": per ray where the tree's angular radius
    seen from the eye exceeds `cells` view-grid cells (the smaller of its
    azimuth and elevation steps), where one direction per tree would be off
    by more than that across its silhouette; one set for the rest."""
    from sylva.kernels.blend import instance_views

    n = len(packed.inst_proto)
    out = np.zeros((n, 16))
    clamped = np.zeros(n, np.uint8)
    if cam.orthographic or views == "ray" or not n:
        return np.ones(n, np.uint8), out, clamped
    if views == "tree":
        per_ray = np.zeros(n, np.uint8)
    else:
        dist = np.linalg.norm(packed.inst_centre - cam.position, axis=1)
        angle = np.degrees(np.arcsin(np.clip(packed.inst_radius / np.maximum(dist, 1e-300), 0.0, 1.0)))
        g = packed.proto_grid[packed.inst_proto]
        step = np.where(g[:, 6] > 0, 180.0 / np.maximum(g[:, 2] - 1.0, 1.0), g[:, :2].min(axis=1))
        per_ray = (angle > float(cells) * step).astype(np.uint8)
    instance_views(np.asarray(cam.position, np.float64), packed.inst_proto, packed.inst_w2l, level,
                   packed.proto_grid, packed.proto_centre, packed.node_off, packed.node_slot, packed.slot_res,
                   weights, out, clamped)
    clamped[per_ray != 0] = 0          # those report what their rays met
    return per_ray, out, clamped
