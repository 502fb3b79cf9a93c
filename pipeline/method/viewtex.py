"""View-direction textures from baked fixed-direction tiles (paper 3.2, 4).

`BakedTree` holds one prototype's bake in memory (tiles with a mip chain, the
shadow texture, and the layout from the atlas header). `synthesize` makes the
texture for one view direction: the four surrounding fixed views are warped by
the paper's t00..t11 into the view, splatted at `supersample` times the LOD
resolution, hole-filled, blended with the corrected bilinear weights and
reduced. Angles are degrees; lengths are the prototype's local units.

The method in the project's words: docs/method.md, section 3 (the paper mode's view textures).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import imageio
from sylva.method.demand import Grid
from sylva.kernels.warp import gather, gather_start, halve, reduce_blend, resolve, splat


def rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def paper_t(a: float, e: float, a_n: float, e_n: float) -> np.ndarray:
    """t = rot_y(e) rot_z(a_n - a) rot_y(-e_n): the fixed view (a_n, e_n) in view (a, e) coordinates."""
    return rot_y(e) @ rot_z(a_n - a) @ rot_y(-e_n)


def view_frame(a: float, e: float) -> np.ndarray:
    """Columns back, right, up of view (a, e) in the tree's frame: rot_z(a) rot_y(-e)."""
    return rot_z(a) @ rot_y(-e)


def blend_weights(da: float, de: float, az: float, el: float) -> np.ndarray:
    """The corrected bilinear weights a00, a01, a10, a11 (paper 3.2 erratum)."""
    da = min(max(da, 0.0), az)
    de = min(max(de, 0.0), el)
    n = az * el
    return np.array([(az - da) * (el - de), (az - da) * de, da * (el - de), da * de]) / n


VIEW_CACHE_BYTES = 16 * 2 ** 20   # per tree asset: about two frames of its view textures


@dataclass
class BakedTree:
    asset: str
    az_step: float
    el_step: float
    resolution: int
    window: float
    centre: np.ndarray
    tiles: dict                              # (i, j) -> full-resolution tile (r, r, 5) float32
    shadow: np.ndarray                       # shadow atlas: a (r, r) tile of opacity per sun variant
    shadow_suns: np.ndarray                  # (k, 3) the variants' suns in the tree's frame
    shadow_bases: np.ndarray                 # (k, 3, 3) rows right, up, back (back: towards the sun)
    shadow_rects: np.ndarray                 # (k, 4) uv rect of each tile in the shadow atlas
    sky_shadow: np.ndarray                   # (r, r) opacity seen from straight above
    sky_basis: np.ndarray                    # rows right, up, back (back: +z)
    content_hash: str
    atlas_path: Path
    shadow_path: Path
    sky_path: Path
    warned: set = field(default_factory=set)
    mips: dict = field(default_factory=dict)   # (i, j) -> mip chain, made on first use
    views: dict = field(default_factory=dict)  # emit's synthesised view textures by key, oldest first
    released: bool = False                     # the blend mode packed the tiles and let them go
    cut: dict = field(default_factory=dict)    # (i, j) -> the blend mode's stored levels (viewblend.tile_levels)
    layout: str = "azel"                       # the direction grid (demand.Grid): azel or octahedral
    octa_size: int = 9
    suns: tuple = ()                           # per other DistantLight direction the tree lit by it alone

    @property
    def grid(self) -> Grid:
        return Grid(self.az_step, self.el_step, self.layout, self.octa_size)

    def remember_view(self, key, value, budget: int | None = None) -> None:
        """Keep a synthesised view texture for later frames (at most budget
        bytes a tree, VIEW_CACHE_BYTES unless given)."""
        budget = VIEW_CACHE_BYTES if budget is None else budget
        self.views.pop(key, None)
        self.views[key] = value
        while len(self.views) > 1 and sum(v[0].nbytes for v in self.views.values()) > budget:
            self.views.pop(next(iter(self.views)))

    def shadow_variant(self, sun_local: np.ndarray) -> int:
        """The shadow tile made for the sun nearest to this one."""
        return int(np.argmax(self.shadow_suns @ np.asarray(sun_local, np.float64)))

    def mip(self, node, texels: int) -> np.ndarray:
        """The smallest level of a tile still at least `texels` across."""
        if self.released:
            raise RuntimeError(f"{self.asset}: the bake's tiles were packed for the blend mode and released")
        if node not in self.mips:
            self.mips[node] = mip_chain(self.tiles[node])
        levels = self.mips[node]
        for level in reversed(levels):
            if level.shape[0] >= texels:
                return level
        return levels[0]


def mip_chain(tile: np.ndarray) -> list[np.ndarray]:
    """The tile and its halvings (box filter; depth weighted by opacity) while they stay even and >= 8."""
    levels = [tile]
    while levels[-1].shape[0] >= 16 and levels[-1].shape[0] % 2 == 0:
        r = levels[-1].shape[0] // 2
        levels.append(np.empty((r, r, 5), np.float32))
        halve(levels[-2], levels[-1])
    return levels


def load_bake(atlas: Path, shadow: Path, sky: Path | None = None, each_tile=None) -> BakedTree:
    """Read the atlas, shadow and sky-shadow EXRs written by the bake stage.

    each_tile(tile), if given, makes what is kept of each tile (in `cut`, the
    float tiles released) as it is cut from the atlas, so the atlas is never
    held twice in floats (the blend mode keeps its stored levels)."""
    pixels, names, attrs = imageio.read_exr_pixels(atlas)
    cells, res, cols = atlas_header(atlas, attrs)[:3]
    stack = imageio.rgbaz(pixels, names)
    if stack is None:
        raise InputError(f"{atlas}: a Sylva bake atlas needs channels R G B A Z, not {' '.join(names)}")
    if each_tile is not None:
        # the blend mode keeps the dome's share of the colour too: (r, r, 8) tiles
        if not set(imageio.CHANNELS["sky"]) <= set(names):
            raise InputError(f"{atlas}: a Sylva bake atlas needs channels {' '.join(imageio.CHANNELS['sky'])} "
                             "(made before format 4): bake it again")
        order = tuple("RGBAZ") + imageio.CHANNELS["sky"]
        # the channels in the bake's own order are a view of the pixels; else each tile is gathered
        stack = pixels[:, :, :8] if tuple(names[:8]) == order else None
        picks = [names.index(c) for c in order]
    tiles, cut = {}, {}
    for k, node in enumerate(cells):
        r, c = divmod(k, cols)
        rows, columns = slice(r * res, (r + 1) * res), slice(c * res, (c + 1) * res)
        tile = stack[rows, columns] if stack is not None else pixels[rows, columns][:, :, picks]
        if each_tile is None:
            tiles[node] = np.ascontiguousarray(tile)
        else:
            tiles[node], cut[node] = None, each_tile(tile)
    del pixels, stack
    return bake_of(atlas, attrs, tiles, cut, shadow, sky, released=each_tile is not None)


ATLAS_KEYS = ("sylva:cells", "sylva:resolution", "sylva:columns", "sylva:grid", "sylva:window", "sylva:centre",
              "sylva:asset", "sylva:contentHash", "sylva:layout", "sylva:octahedralSize")


def atlas_header(atlas: Path, attrs: dict) -> tuple:
    """(cells, resolution, columns, (az, el) steps, window, centre) from an atlas's header attributes."""
    try:
        cells = [tuple(c) for c in json.loads(attrs["sylva:cells"])]
        res, cols = int(attrs["sylva:resolution"]), int(attrs["sylva:columns"])
        az, el = (float(v) for v in json.loads(attrs["sylva:grid"]))
        window = float(attrs["sylva:window"])
        centre = np.asarray(json.loads(attrs["sylva:centre"]), np.float64)
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(f"{atlas}: not a Sylva bake atlas (header: {exc})") from exc
    return cells, res, cols, (az, el), window, centre


def bake_of(atlas: Path, attrs: dict, tiles: dict, cut: dict, shadow: Path, sky: Path | None,
            released: bool) -> BakedTree:
    """The BakedTree of an atlas's header attributes and tiles (or their stored
    levels, `cut`), with its shadow and sky-shadow EXRs read."""
    atlas = Path(atlas)
    sky = Path(sky) if sky else atlas.with_name(atlas.name.replace(".atlas.exr", ".sky.exr"))
    _, res, _, (az, el), window, centre = atlas_header(atlas, attrs)
    sch, sattrs = imageio.read_exr(shadow)
    suns = np.asarray(json.loads(sattrs["sylva:suns"]), np.float64).reshape(-1, 3)
    bases = np.asarray(json.loads(sattrs["sylva:bases"]), np.float64).reshape(-1, 3, 3)
    s_cols = int(sattrs["sylva:columns"])
    h, w = sch["A"].shape
    rects = np.array([[(k % s_cols) * res / w, (k // s_cols) * res / h, ((k % s_cols) + 1) * res / w,
                       ((k // s_cols) + 1) * res / h] for k in range(len(suns))], np.float64)
    kch, kattrs = imageio.read_exr(sky)
    sky_basis = np.asarray(json.loads(kattrs["sylva:basis"]), np.float64)
    tree = BakedTree(str(attrs.get("sylva:asset", atlas.stem)), az, el, res, window, centre, tiles,
                     np.ascontiguousarray(sch["A"]), suns, bases, rects, np.ascontiguousarray(kch["A"]), sky_basis,
                     str(attrs["sylva:contentHash"]), Path(atlas), Path(shadow), Path(sky))
    tree.cut, tree.released = cut, released
    tree.layout = str(attrs.get("sylva:layout", "azel"))
    tree.octa_size = int(attrs.get("sylva:octahedralSize", 9))
    if tree.layout not in ("azel", "octahedral"):
        raise InputError(f"{atlas}: unknown direction layout {tree.layout!r} in its header")
    return tree


def choose_views(bake: BakedTree, az: float, el: float):
    """The (node, weight) pairs for a view; clamps to the baked cells.

    Returns (pairs, clamped): clamped is True when the view lay outside what was
    baked and the nearest baked directions were used instead."""
    if bake.layout == "octahedral":
        pairs = [(node, float(w)) for node, w in bake.grid.corners(az, el) if w > 0]
        if all(node in bake.tiles for node, _ in pairs):
            return pairs, False
        return [(_nearest_node(bake, az, el), 1.0)], True
    n_az = int(round(360.0 / bake.az_step))
    n_el = int(round(180.0 / bake.el_step)) + 1
    a = az % 360.0
    i0 = min(int(a // bake.az_step), n_az - 1)
    j0 = min(max(int((el + 90.0) // bake.el_step), 0), n_el - 2)
    da, de = a - i0 * bake.az_step, el - (-90.0 + j0 * bake.el_step)
    nodes = [(i0, j0), (i0, j0 + 1), ((i0 + 1) % n_az, j0), ((i0 + 1) % n_az, j0 + 1)]
    w = blend_weights(da, de, bake.az_step, bake.el_step)
    if all(node in bake.tiles for node, wk in zip(nodes, w) if wk > 0):
        return [(node, float(wk)) for node, wk in zip(nodes, w) if wk > 0], False
    rows = sorted({j for _, j in bake.tiles})
    if rows:   # clamp the elevation into the baked rows, then retry
        lo = -90.0 + rows[0] * bake.el_step
        hi = -90.0 + rows[-1] * bake.el_step
        e2 = min(max(el, lo), hi)
        if e2 != el:
            pairs, _ = choose_views(bake, az, e2)
            if pairs and all(n in bake.tiles for n, _ in pairs):
                return pairs, True
    return [(_nearest_node(bake, a, el), 1.0)], True


def _nearest_node(bake: BakedTree, az: float, el: float):
    """The baked direction nearest to (az, el)."""
    v = view_frame(az, el)[:, 0]
    return max(bake.tiles, key=lambda n: float(view_frame(*_node_dir(bake, n))[:, 0] @ v))


def _node_dir(bake: BakedTree, node) -> tuple[float, float]:
    return bake.grid.node_direction(*node)


WARPS = ("splat", "gather")


@dataclass(frozen=True)
class Synthesis:
    """How the paper mode makes view textures. warp: splat (the paper's forward
    warp: every texel of the four fixed views splatted at its depth, holes
    filled) or gather (per target texel a ray met with each view's tile by its
    depth, `iterations` parallax corrections, as the blend mode's rays do);
    supersample: target texels per LOD texel across (0: the warp's own, 2 for
    splat, 1 for gather, whose source is the mip level of the target's texel);
    view_error: the parallax, in texels of the texture, that a view may be off
    the texture it uses (one made for a nearby direction: another instance's
    or an earlier frame's), which sets the bins of view direction that share
    one texture (emit.frame_needs)."""
    warp: str = "splat"
    supersample: int = 0
    iterations: int = 1
    view_error: float = 0.25

    @property
    def samples(self) -> int:
        return int(self.supersample) or (2 if self.warp == "splat" else 1)

    def check(self, cli: bool = False) -> "Synthesis":
        """self, or InputError naming the setting (the emit's option with cli)."""
        def name(key, value):
            return f"--{key.replace('_', '-')} {value!r}" if cli else f"impostor setting {key}={value!r}"

        if self.warp not in WARPS:
            raise InputError(f"{name('warp', self.warp)}: one of {', '.join(WARPS)}")
        if not (isinstance(self.supersample, int) and 0 <= self.supersample <= 4):
            raise InputError(f"{name('supersample', self.supersample)}: an integer 0..4 (0: the warp's own)")
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 8):
            raise InputError(f"{name('iterations', self.iterations)}: an integer 0..8")
        if not (isinstance(self.view_error, (int, float)) and 0 < float(self.view_error) <= 64):
            raise InputError(f"{name('view_error', self.view_error)}: texels of parallax, above 0 and at most 64")
        return self


def synthesize(bake: BakedTree, az: float, el: float, resolution: int, supersample: int = 2, warp: str = "splat",
               iterations: int = 1):
    """(texture (n, n, 5): premultiplied rgb, opacity, depth; the views used; clamped).

    Supersampling past the baked resolution adds nothing, so it drops to 1 there."""
    pairs, clamped = choose_views(bake, az, el)
    supersample = max(1, min(int(supersample), bake.resolution // max(int(resolution), 1)))
    n = int(resolution) * int(supersample)
    out = np.zeros((int(resolution), int(resolution), 5), np.float32)
    if warp == "gather":
        frame = view_frame(az, el)
        changes = [view_frame(*_node_dir(bake, node)).T @ frame for node, _ in pairs]
        start = np.zeros((n, n, 2))
        for (node, w), m in zip(pairs, changes):
            gather_start(bake.mip(node, n), m, bake.window, w, start)
        acc = np.zeros((n, n, 5))
        for (node, w), m in zip(pairs, changes):
            gather(bake.mip(node, n), m, bake.window, int(iterations), w, start, acc)
        full = acc.astype(np.float32)
        a = acc[..., 3]
        full[..., 4] = np.where(a > 0, acc[..., 4] / np.where(a > 0, a, 1.0), 0.0)
        if supersample == 1:
            return full, pairs, clamped
        reduce_blend(full[None], np.ones(1), int(supersample), out)
        return out, pairs, clamped
    warped = np.zeros((len(pairs), n, n, 5), np.float32)
    weights = np.zeros(len(pairs))
    for k, (node, w) in enumerate(pairs):
        a_n, e_n = _node_dir(bake, node)
        t = paper_t(az, el, a_n, e_n)
        acc = np.zeros((n, n, 5))
        count = np.zeros((n, n), np.int32)
        splat(bake.mip(node, n), t, bake.window, acc, count)
        resolve(acc, count, warped[k])
        weights[k] = w
    reduce_blend(warped, weights, int(supersample), out)
    return out, pairs, clamped
