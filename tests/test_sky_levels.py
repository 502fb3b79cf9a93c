"""Surface sky maps in levels (method/packing.SkyTiles, kernels/shadowmap.sky_map_value,
kernels/probe._mark_tile): a far surface reads a coarser level of its map, each
coarse texel the mean over its area.

Checked against what the code does not compute itself: the level a read takes
against log2 of the footprint (a map whose every level holds its own constant),
a coarse texel against the brute-force mean of point estimates over its area
(a dense box standing on the ground, the texel across its edge), every read of
a marked map being made (no NaN) at footprints across and on the levels'
boundaries, and a frame's pixels against the frame read from the finest level.
"""
from __future__ import annotations

import math

import numpy as np
from pxr import Gf

from helpers_stages import box_asset, stage_with_volumes
from sylva.kernels import dome as dome_kernels
from sylva.kernels.shadowmap import sky_map_value
from sylva.kernels.volume import surface_sky
from sylva.method import packing
from sylva.method.packing import cosine_directions
from sylva.render import volume
from sylva.scene import scene_index


def _row_stage(tmp_path, eye=(2.5, -12.0, 1.0), target=(2.5, 0.0, 1.0), res=(40, 24)):
    dense, dims = box_asset(tmp_path, name="dense", value=50.0)
    m = lambda s, t: Gf.Matrix4d(Gf.Vec4d(s, s, s, 1)).SetTranslateOnly(Gf.Vec3d(*t))   # noqa: E731
    boxes = [(dense, dims, m(1, (0, 0, 0))), (dense, dims, m(1, (3, 4, 0))), (dense, dims, m(1, (-6, 9, 0)))]
    stage = stage_with_volumes(tmp_path, boxes, eye=eye, target=target, sun=(0.4, -0.3, 1.0), sky=(0.3, 0.4, 0.5),
                               ground=True, res=res, focal=50.0, aperture=30.0)
    return scene_index.read_scene(stage, 0)


def _tiles(scene, pixels=2.0, directions=8):
    forest = packing.pack(scene)
    packing.attach_meshes(forest, scene)
    tiles = packing.SkyTiles(forest, forest.min_spacing, True, directions, 0.5 * forest.min_spacing,
                             packing.SKY_REACH * packing.trees_extent(forest), pixels)
    return forest, tiles


def _plane_points(row, rng, n, part=1.0):
    """n points on the level-0 grid of layout row `row`, in the first `part` of it along u and v."""
    o, u, v = row[0:3], row[3:6], row[6:9]
    u0, v0, step, nu, nv = row[9], row[10], row[11], int(row[12]), int(row[13])
    fu, fv = rng.random(n) * (nu - 1) * part, rng.random(n) * (nv - 1) * part
    return o + (u0 + fu * step)[:, None] * u + (v0 + fv * step)[:, None] * v


def test_a_read_takes_the_level_whose_texel_spans_the_pixels_asked_linear_between_two(tmp_path):
    """Each level holds its own constant (level l: l + 1), so a read is 1 + the
    fractional level it took: log2(foot * pixels / step), clamped to the levels
    there are. The layout: the texel doubles from level to level, each level's
    texels their own, the triangles naming level 0."""
    scene = _row_stage(tmp_path)
    forest, tiles = _tiles(scene, pixels=2.0)
    gi = int(tiles.tri_group[0])
    base = tiles.groups[gi]
    levels = int(base[15])
    assert levels >= 4 and base[16] == 2.0
    rows = tiles.groups[gi:gi + levels]
    np.testing.assert_allclose(rows[:, 11], base[11] * 2.0 ** np.arange(levels))
    sizes = (rows[:, 12] * rows[:, 13]).astype(int)
    np.testing.assert_array_equal(rows[1:, 14], rows[:-1, 14] + sizes[:-1])         # packed, disjoint
    for lv in range(levels):
        off = int(rows[lv, 14])
        tiles.sky_map[off:off + sizes[lv]] = lv + 1.0
    rng = np.random.default_rng(5)
    pts = _plane_points(base, rng, 200)
    # footprints over every level and beyond, some exactly on a level's texel
    foot = np.concatenate([base[11] / 2.0 * 2.0 ** rng.uniform(-2.0, levels + 1.0, 180),
                           base[11] / 2.0 * 2.0 ** np.arange(levels + 1, dtype=float)[:20 % (levels + 2)]])
    foot = np.resize(foot, len(pts))
    for p, f in zip(pts, foot):
        r, g, b = sky_map_value(p[0], p[1], p[2], 0, f, tiles.tri_group, tiles.groups, tiles.sky_map)
        want = 1.0 + min(max(math.log2(f * 2.0 / base[11]), 0.0), levels - 1.0)
        assert abs(r - want) < 2e-4 and r == g == b, (f, r, want)
    # no levels asked for: one level, whatever the footprint
    _, flat = _tiles(scene, pixels=0.0)
    row = flat.groups[int(flat.tri_group[0])]
    assert row[15] == 1 and len(flat.groups) == 1 and len(flat.grids) == 1


def test_the_tiles_marked_for_reads_hold_every_texel_the_reads_touch_in_every_level(tmp_path):
    """ensure() at one point seen through a pixel of some width, on or around a
    level's boundary, makes every texel the same read then takes (it is not
    NaN), and not the whole map; each point on a map of its own, so no other
    point's tiles stand in for its own."""
    scene = _row_stage(tmp_path)
    forest, tiles = _tiles(scene, pixels=2.0)
    base = tiles.groups[int(tiles.tri_group[0])]
    levels = int(base[15])
    rng = np.random.default_rng(11)
    pts = _plane_points(base, rng, 40)
    on = base[11] / 2.0 * 2.0 ** rng.integers(0, levels, 40).astype(float)
    foot = np.where(np.arange(40) % 2 == 0, on * (1.0 + rng.choice([-1e-9, 0.0, 1e-9], 40)),
                    base[11] / 2.0 * 2.0 ** rng.uniform(-1.0, levels, 40))
    for p, f in zip(pts, foot):
        forest, tiles = _tiles(scene, pixels=2.0)
        tiles.ensure(forest, p[None], np.zeros(1, np.int64), [f])
        assert 0 < tiles.tiles_done() < tiles.tiles_total()
        r, _, _ = sky_map_value(p[0], p[1], p[2], 0, f, tiles.tri_group, tiles.groups, tiles.sky_map)
        assert np.isfinite(r) and 0.0 < r <= 1.0 + 1e-6, f


def test_a_coarse_texel_is_the_mean_of_the_sky_over_its_area(tmp_path):
    """A dense box stands on the ground; a texel 1 unit wide straddles its edge (40%
    under it, where the sky is hidden, 60% beside it). The spread estimate (one
    point of the texel a direction) matches the brute-force mean of 256 point
    estimates over the texel, and differs from the value at its centre."""
    dense, dims = box_asset(tmp_path, name="dense", value=50.0)          # [0, 2]^3, on the ground
    stage = stage_with_volumes(tmp_path, [(dense, dims, None)], eye=(1, -12, 1), target=(1, 0, 1),
                               sky=(0.3, 0.4, 0.5), ground=True)
    scene = scene_index.read_scene(stage, 0)
    forest = packing.pack(scene)
    packing.attach_meshes(forest, scene)
    env_frame, env_map = dome_kernels.arrays(forest.dome, 8)
    dirs = cosine_directions(1024)

    def estimate(centres, spread, ids):
        out = np.ones((len(centres), 1), np.float32)
        surface_sky(np.ascontiguousarray(centres, np.float64), np.tile([0.0, 0.0, 1.0], (len(centres), 1)),
                    np.ascontiguousarray(spread, np.float64), np.asarray(ids, np.int64), dirs, False, env_frame,
                    env_map, forest.min_spacing, True, packing.grids(forest), forest.bvh, forest.tris, out)
        return out[:, 0]

    centre = np.array([2.1, 1.0, 0.0])
    spread = np.array([[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]])
    coarse = estimate(centre[None], spread, [7])[0]
    g = (np.arange(16) + 0.5) / 16 - 0.5
    sub = np.array([centre + (a, b, 0.0) for a in g for b in g])
    brute = float(estimate(sub, np.zeros((len(sub), 6)), np.zeros(len(sub))).mean())
    at_centre = estimate(centre[None], np.zeros((1, 6)), [7])[0]
    assert abs(coarse - brute) < 0.03, (coarse, brute)
    assert abs(at_centre - brute) > 0.1, (at_centre, brute)
    # another texel's draw of points: the same mean within the estimate's noise, not the same number
    other = estimate(centre[None], spread, [8])[0]
    assert other != coarse and abs(other - brute) < 0.03


def test_a_frame_read_from_the_levels_is_the_frame_read_from_the_finest_map_within_a_little(tmp_path):
    """The volume at grid sky shadows (the ground read from the map) over a long,
    grazing view of the ground: with levels (2 pixels a texel) it makes fewer
    tiles (11 against 30); 99% of its pixels stay within 1% of those read from the
    finest level everywhere (mean 0.06%; read by the footprint's long side alone,
    7 tiles and a mean of 0.11%). The rest is the dense boxes' contact with the ground seen at
    1/16 incidence: a texel there spans the pixel's long side over
    camera.MAX_ANISOTROPY, 4 pixel widths across the view (camera.surface_foot),
    and blurs the edge."""
    scene = _row_stage(tmp_path, eye=(2.5, -30.0, 2.0), target=(2.5, 20.0, 0.0), res=(96, 48))
    settings = {"sun_shadows": "grid", "sky_shadows": "grid", "surface_step": 0.5, "map_directions": 64}
    fine = volume.render(scene, settings)
    coarse = volume.render(scene, {**settings, "surface_map_pixels": 2.0})
    print("sky tiles", coarse["stats"]["sky_tiles"], fine["stats"]["sky_tiles"])
    assert coarse["stats"]["sky_tiles"] * 2 < fine["stats"]["sky_tiles"]
    a, b = fine["color"], coarse["color"]
    assert not np.isnan(b).any()
    rel = (np.abs(a - b) / np.maximum(a, 1e-3)).max(-1)
    print("relative difference p99 %.4f mean %.5f max %.4f" % (np.percentile(rel, 99), rel.mean(), rel.max()))
    assert np.percentile(rel, 99) < 0.0125 and rel.mean() < 0.001 and rel.max() < 0.2, \
        (np.percentile(rel, 99), rel.mean(), rel.max())
    assert rel.max() > 0.01                              # the far ground did read coarse levels
