"""The emit stage: view textures from baked tiles (paper 3.2), LOD, the
awkward view directions, and per-frame layers stitched as value clips."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from sylva.jobs import bake as bake_mod, emit as emit_mod
from sylva.method import viewtex
from sylva.scene import scene_index
from sylva.tools import validation
from sylva.kernels.warp import resolve
from sylva.plugins import emit as emit_plugin
from conftest import SAMPLES, run_sylva


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sample oak baked on the full sphere at 64 texels."""
    tmp = tmp_path_factory.mktemp("bake")
    scene, grid, demands = bake_mod.analyse(scene_index.open_stage(SAMPLES / "single_tree.usda"), [1.0])
    from sylva.plugins import bake as bake_plugin
    d = demands[0]
    d.nodes = {(i, j) for i in range(grid.n_az) for j in range(grid.n_el)}
    d.finest_texel = 0.3
    ctx = bake_plugin.BakeContext(scene=scene, grid=grid, bake_dir=tmp, max_resolution=64)
    result = bake_plugin.run(ctx, d)
    return viewtex.load_bake(result.paths.atlas, result.paths.shadow, result.paths.sky)


def test_at_a_fixed_direction_the_view_texture_is_the_baked_tile(baked):
    for node in [(0, 3), (4, 4), (7, 2)]:
        a, e = node[0] * 30.0, -90.0 + node[1] * 30.0
        tex, pairs, clamped = viewtex.synthesize(baked, a, e, baked.resolution)
        assert pairs == [(node, 1.0)] and not clamped
        np.testing.assert_allclose(tex, baked.tiles[node], atol=1e-6)
        half, _, _ = viewtex.synthesize(baked, a, e, baked.resolution // 2)
        reduced = baked.mip(node, baked.resolution // 2)
        np.testing.assert_allclose(half[..., :4], reduced[..., :4], atol=1e-5)


def test_mip_levels_average_colour_and_weight_depth_by_opacity():
    tile = np.zeros((32, 32, 5), np.float32)
    tile[0, 0] = (0.2, 0.4, 0.6, 0.8, 3.0)      # one box of four: two opaque-ish texels, two empty
    tile[0, 1] = (0.1, 0.1, 0.1, 0.2, -2.0)
    tile[1, 1, 4] = 7.0                         # depth of an empty texel counts for nothing
    levels = viewtex.mip_chain(tile)
    assert [lv.shape[0] for lv in levels] == [32, 16, 8]
    np.testing.assert_allclose(levels[1][0, 0], [0.075, 0.125, 0.175, 0.25, (0.8 * 3 - 0.2 * 2) / 1.0], rtol=1e-6)
    assert levels[1][5, 5, 4] == 0.0 and levels[2][0, 0, 3] == pytest.approx(0.0625)


def test_weights_sum_to_one_and_are_continuous_across_cell_borders(baked):
    for da in np.linspace(0, 30, 13):
        for de in np.linspace(0, 30, 13):
            w = viewtex.blend_weights(da, de, 30.0, 30.0)
            assert w.sum() == pytest.approx(1.0) and (w >= 0).all()
    eps = 1e-3
    left, _, _ = viewtex.synthesize(baked, 60.0 - eps, 10.0, 48)
    right, _, _ = viewtex.synthesize(baked, 60.0 + eps, 10.0, 48)
    step, _, _ = viewtex.synthesize(baked, 61.0, 10.0, 48)
    jump = np.abs(left - right)[..., :4].mean()
    degree = np.abs(right - step)[..., :4].mean()
    assert jump < 0.05 * degree + 1e-6      # no pop at the border: far below one degree's change
    up, _, _ = viewtex.synthesize(baked, 45.0, 30.0 - eps, 48)
    down, _, _ = viewtex.synthesize(baked, 45.0, 30.0 + eps, 48)
    assert np.abs(up - down)[..., :4].mean() < 0.05 * degree + 1e-6


def test_paper_rotations_match_the_analytic_change_of_frame():
    # the change of frame written from the bake's documented basis vectors
    # (back, right, up as explicit trigonometry, _basis below), not from
    # viewtex's rotation helpers: t maps a point's (back, right, up)
    # coordinates in the fixed view (a_n, e_n) to those in the view (a, e)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(3, 50))
    for a, e, a_n, e_n in [(10, 15, 0, 0), (10, 15, 0, 30), (10, 15, 30, 0), (10, 15, 30, 30),
                           (359, -80, 330, -90), (200, 89, 210, 90), (95, -40, 120, -30)]:
        t = viewtex.paper_t(a, e, a_n, e_n)
        to = np.stack(_basis(a, e), axis=1)             # columns back, right, up in the tree's frame
        frm = np.stack(_basis(a_n, e_n), axis=1)
        world = frm @ pts                               # the points in the tree's frame
        np.testing.assert_allclose(t @ pts, to.T @ world, atol=1e-12)
        assert np.linalg.det(t) == pytest.approx(1.0)


def test_hole_filling_fills_isolated_misses_and_leaves_background_empty():
    n = 9
    acc = np.zeros((n, n, 5))
    count = np.ones((n, n), np.int32)            # every texel reached ...
    acc[2:7, 2:7, :4] = [0.2, 0.4, 0.1, 0.8]     # ... an opaque-ish square on empty background
    acc[2:7, 2:7, 4] = 0.8 * 0.5
    count[4, 4] = 0                              # one texel inside it missed by the splat
    acc[4, 4] = 0
    count[0, 0] = 0                              # a miss in the background
    out = np.zeros((n, n, 5), np.float32)
    filled = resolve(acc, count, out)
    np.testing.assert_allclose(out[4, 4, :4], [0.2, 0.4, 0.1, 0.8], atol=1e-6)
    assert out[4, 4, 4] == pytest.approx(0.5)
    assert (out[0, 0] == 0).all() and (out[8, 8] == 0).all() and filled == 2
    lonely = np.zeros((n, n, 5))
    none = np.zeros((n, n), np.int32)
    out2 = np.zeros((n, n, 5), np.float32)
    assert resolve(lonely, none, out2) == 0 and (out2 == 0).all()


def test_awkward_directions_give_finite_textures(baked):
    a, _, _ = viewtex.synthesize(baked, 359.999, 20.0, 32)
    b, _, _ = viewtex.synthesize(baked, 0.001, 20.0, 32)
    assert np.isfinite(a).all() and np.abs(a - b)[..., :4].mean() < 2e-3       # wraps at 360
    for el in (90.0, -90.0, 89.9999, -89.9999):
        tex, pairs, clamped = viewtex.synthesize(baked, 123.0, el, 32)
        assert np.isfinite(tex).all() and not clamped and tex[..., 3].max() > 0.1   # the poles


def test_view_outside_the_baked_elevations_is_clamped(baked):
    partial = viewtex.BakedTree(**{**baked.__dict__, "tiles": {k: v for k, v in baked.tiles.items() if k[1] <= 4},
                                   "mips": {}, "warned": set()})
    tex, pairs, clamped = viewtex.synthesize(partial, 45.0, 75.0, 32)
    assert clamped and all(node[1] <= 4 for node, _ in pairs) and np.isfinite(tex).all()


def _emit(tmp_path, stage_path, frames, *extra, max_resolution="32"):
    bake_dir, emit_dir = tmp_path / "bake", tmp_path / "emit"
    run_sylva("bake", stage_path, "--frames", frames, "--bake-dir", bake_dir, "--max-resolution", max_resolution,
              *extra, check=0)
    return run_sylva("emit", stage_path, "--frames", frames, "--bake-dir", bake_dir, "--emit-dir",
                     emit_dir, check=0), bake_dir, emit_dir


def test_frames_stitch_into_clips_that_step_with_time(tmp_path):
    proc, bake_dir, emit_dir = _emit(tmp_path, SAMPLES / "single_tree.usda", "1:4")
    assert proc.stdout.count("billboards from") == 4
    stage = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    stage.GetSessionLayer().subLayerPaths.append(str(bake_dir / "single_tree.bake.usda"))
    stage.GetSessionLayer().subLayerPaths.append(str(emit_dir / "single_tree.emit.usda"))
    bb = stage.GetPrimAtPath("/World/SylvaEmit/Billboards/bb_0000")
    assert bb.HasAPI("SylvaBillboardAPI") and bb.IsA(UsdGeom.Mesh)
    pts = [np.asarray(UsdGeom.Mesh(bb).GetPointsAttr().Get(f)) for f in (1, 2, 3)]
    assert np.abs(pts[0] - pts[1]).max() > 0.1 and np.abs(pts[1] - pts[2]).max() > 0.1
    for f in (1, 3):
        atlas = bb.GetAttribute("sylva:billboard:atlas").Get(f)
        assert atlas.resolvedPath.endswith(f"single_tree.views.{f:04d}.exr")
    card = stage.GetPrimAtPath("/World/SylvaEmit/ShadowCards/sc_0000")
    assert UsdGeom.Imageable(card).ComputePurpose() == UsdGeom.Tokens.guide
    problems = validation.usd_builtin(stage)
    assert not [p for p in problems if p.severity == "error"], problems
    for layer in sorted(emit_dir.glob("*.usda")):
        assert not validation.usd_builtin(Usd.Stage.Open(str(layer))), layer
    again, _, _ = _emit(tmp_path, SAMPLES / "single_tree.usda", "1:4")
    assert again.stdout.count("up to date") >= 4


def test_chunks_emitted_apart_stitch_into_one_clip_set(tmp_path):
    """Frames emitted by separate calls (farm chunks) end up in one clip set;
    the topology is made once and remade only when the scene's prims change."""
    stage_path = SAMPLES / "single_tree.usda"
    bake_dir, emit_dir = tmp_path / "bake", tmp_path / "emit"
    run_sylva("bake", stage_path, "--frames", "1:4", "--bake-dir", bake_dir, "--max-resolution", 32, check=0)
    run_sylva("emit", stage_path, "--frames", "3:4", "--bake-dir", bake_dir, "--emit-dir", emit_dir, check=0)
    topo = emit_dir / "single_tree.emit.topology.usda"
    first = topo.stat().st_mtime_ns
    run_sylva("emit", stage_path, "--frames", "1:2", "--bake-dir", bake_dir, "--emit-dir", emit_dir, check=0)
    assert topo.stat().st_mtime_ns == first             # same prims: the topology is kept
    stage = emit_mod.open_with_bake(stage_path, bake_dir)
    stage.GetSessionLayer().subLayerPaths.insert(0, str(emit_dir / "single_tree.emit.usda"))
    prim = stage.GetPrimAtPath("/World/SylvaEmit")
    clips = Usd.ClipsAPI(prim)
    assert [p.path for p in clips.GetClipAssetPaths()] == [f"./single_tree.emit.{f:04d}.usda" for f in (1, 2, 3, 4)]
    assert [tuple(t) for t in clips.GetClipTimes()] == [(f, f) for f in (1.0, 2.0, 3.0, 4.0)]
    bb = stage.GetPrimAtPath("/World/SylvaEmit/Billboards/bb_0000")
    for f in (1, 2, 3, 4):
        own = Usd.Stage.Open(str(emit_dir / f"single_tree.emit.{f:04d}.usda"))
        want = own.GetPrimAtPath("/World/SylvaEmit/Billboards/bb_0000").GetAttribute("points").Get(f)
        assert np.allclose(np.asarray(bb.GetAttribute("points").Get(f)), np.asarray(want))
    assert not [p for p in validation.usd_builtin(stage) if p.severity == "error"]
    # a topology from another scene (another key) is remade, never trusted
    from pxr import Sdf
    layer = Sdf.Layer.FindOrOpen(str(topo))
    layer.customLayerData = {"sylva:topologyKey": "stale"}
    layer.Save()
    run_sylva("emit", stage_path, "--frames", "1", "--bake-dir", bake_dir, "--emit-dir", emit_dir, check=0)
    layer.Reload()
    assert layer.customLayerData["sylva:topologyKey"] == emit_plugin.topology_key(scene_index.read_scene(stage, 1))


def test_view_textures_are_reused_across_frames_and_do_not_depend_on_order(tmp_path):
    """A view texture depends only on its bin (made at the bin's centre), so a
    later frame takes it from the cache, and a frame emitted alone equals the
    same frame emitted after others, bit for bit."""
    from sylva.io import imageio
    stage_path = SAMPLES / "single_tree.usda"
    bake_dir = tmp_path / "bake"
    run_sylva("bake", stage_path, "--frames", "1:3", "--bake-dir", bake_dir, "--max-resolution", 32, check=0)
    cache = {}
    first, _ = emit_mod.emit(stage_path, "1:3", bake_dir=bake_dir, emit_dir=tmp_path / "a", out=lambda m: None,
                             bake_cache=cache)
    again, _ = emit_mod.emit(stage_path, "3", bake_dir=bake_dir, emit_dir=tmp_path / "b", out=lambda m: None,
                             bake_cache=cache)
    assert again[0].reused == again[0].textures > 0
    alone, _ = emit_mod.emit(stage_path, "3", bake_dir=bake_dir, emit_dir=tmp_path / "c", out=lambda m: None)
    assert alone[0].reused == 0
    pixels = [imageio.read_exr(r.atlas)[0] for r in (first[2], again[0], alone[0])]
    for other in pixels[1:]:
        assert all(np.array_equal(pixels[0][c], other[c]) for c in "RGBAZ")


def test_culling_inside_and_sharing(tmp_path, sample_copy):
    stage_path = sample_copy / "forest.usda"
    proc, bake_dir, emit_dir = _emit(tmp_path, stage_path, "55,80", "--azimuth-step", "90",
                                     "--elevation-step", "90")
    stage = emit_mod.open_with_bake(stage_path, bake_dir)
    scene = scene_index.read_scene(stage, 55)
    ctx = emit_plugin.EmitContext(scene=scene, bakes=emit_mod.load_bakes(scene, {}), emit_dir=emit_dir, stem="x")
    entries, textures, stats = emit_plugin.frame_needs(ctx)
    assert stats["culled"] > 50                              # frame 55 looks down on part of the forest
    cam = scene.camera
    for entry, m in zip(entries, scene.instances.to_world):
        behind = (np.linalg.inv(cam.to_world) @ np.append(m[:3, 3], 1.0))[2] > 20.0
        if behind:
            assert entry is None
    # far trees that look alike share a texture: a camera very far away sees them all the same way
    far = scene.camera.__class__(**{**scene.camera.__dict__,
                                    "to_world": _look(np.array([0.0, -4000.0, 1500.0]), np.zeros(3))})
    import dataclasses
    far_scene = dataclasses.replace(scene, camera=far)
    e2, t2, s2 = emit_plugin.frame_needs(dataclasses.replace(ctx, scene=far_scene))
    assert len(t2) < sum(e is not None for e in e2)
    # a camera inside a tree: that instance is culled with a note, the rest still emit
    m0 = scene.instances.to_world[0]
    inside = scene.camera.__class__(**{**scene.camera.__dict__, "to_world": _look(m0[:3, 3] + [0, 0, 5.0],
                                                                                  m0[:3, 3] + [0, 30, 5.0])})
    e3, t3, s3 = emit_plugin.frame_needs(dataclasses.replace(ctx, scene=dataclasses.replace(scene, camera=inside)))
    assert s3["inside"] >= 1 and e3[0] is None


def _look(eye, target):
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0, 0, 1.0], back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


def test_emit_without_a_bake_is_a_clear_error(tmp_path):
    proc = run_sylva("emit", SAMPLES / "single_tree.usda", "--bake-dir", tmp_path / "none",
                     "--emit-dir", tmp_path / "emit")
    assert proc.returncode == 2 and "no bake" in proc.stderr and "sylva bake" in proc.stderr
    assert not (tmp_path / "emit").exists()


def test_lod_target_scales_the_texture_resolution(tmp_path, sample_copy):
    stage_path = sample_copy / "forest.usda"
    _, bake_dir, emit_dir = _emit(tmp_path, stage_path, "55", "--azimuth-step", "90", "--elevation-step", "90",
                                  max_resolution="128")
    stage = emit_mod.open_with_bake(stage_path, bake_dir)
    scene = scene_index.read_scene(stage, 55)
    bakes = emit_mod.load_bakes(scene, {})
    sizes = {}
    for lod in (1.0, 0.25):
        ctx = emit_plugin.EmitContext(scene=scene, bakes=bakes, emit_dir=emit_dir, stem="x", lod_target=lod)
        _, textures, _ = emit_plugin.frame_needs(ctx)
        sizes[lod] = sum(v[3] ** 2 for v in textures.values())
    assert sizes[0.25] < 0.5 * sizes[1.0]
    bad = run_sylva("emit", stage_path, "--bake-dir", bake_dir, "--emit-dir", emit_dir, "--lod-target", "0")
    assert bad.returncode == 2 and "--lod-target 0" in bad.stderr


def test_a_view_cache_smaller_than_a_frame_never_drops_what_the_frame_reads(tmp_path, monkeypatch):
    """Consecutive frames of the forest with a view cache of one texture a tree:
    every remembered texture evicts another, including ones the frame reuses and
    has still to read (frame 3 of `sylva render --frames 1:3` once failed so).
    The frames must still equal the same frames emitted without any reuse."""
    from sylva.io import imageio
    stage_path = SAMPLES / "forest.usda"
    bake_dir = tmp_path / "bake"
    run_sylva("bake", stage_path, "--frames", "41:43", "--bake-dir", bake_dir, "--max-resolution", 32, check=0)
    monkeypatch.setattr(viewtex, "VIEW_CACHE_BYTES", 1)
    cache = {}
    small = dict(resolution=(320, 180), out=lambda m: None)
    shot, _ = emit_mod.emit(stage_path, "41:43", bake_dir=bake_dir, emit_dir=tmp_path / "a", bake_cache=cache, **small)
    assert sum(r.reused for r in shot) > 0, "no texture was reused: the case is not exercised"
    for r in shot:
        alone, _ = emit_mod.emit(stage_path, f"{r.frame:g}", bake_dir=bake_dir, emit_dir=tmp_path / "b", **small)
        a, b = imageio.read_exr(r.atlas)[0], imageio.read_exr(alone[0].atlas)[0]
        assert all(np.array_equal(a[c], b[c]) for c in "RGBAZ"), r.frame


def _basis(az, el):
    a, e = np.radians(az), np.radians(el)
    back = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    return back, right, np.cross(back, right)


def _point_bake(X, res=64, radius=1.0, step=30.0):
    """A bake of one small opaque patch at the tree-frame point X, made from
    the documented tile convention alone (plugins/bake: right (-sin a, cos a,
    0), up = back x right, back the view direction; the tile spans the
    bounding sphere's diameter, row 0 at the top; Z is the distance from the
    plane through the centre, positive away from the viewer). The patch sits
    on whole texels, so each tile holds a point X' near X: returned per node."""
    tiles, points = {}, {}
    for i in range(int(360 / step)):
        for j in range(int(180 / step) + 1):
            back, right, up = _basis(i * step, -90 + j * step)
            col = (X @ right + radius) / (2 * radius) * res - 0.5
            row = (radius - X @ up) / (2 * radius) * res - 0.5
            tile = np.zeros((res, res, 5), np.float32)
            r0, c0 = int(round(row)), int(round(col))
            tile[r0 - 2:r0 + 3, c0 - 2:c0 + 3] = (1.0, 1.0, 1.0, 1.0, -(X @ back))
            tiles[(i, j)] = tile
            u, v = (c0 + 0.5) / res * 2 * radius - radius, radius - (r0 + 0.5) / res * 2 * radius
            points[(i, j)] = u * right + v * up + (X @ back) * back
    z = np.zeros((res, res), np.float32)
    bake = viewtex.BakedTree("point", step, step, res, 2 * radius, np.zeros(3), tiles, z, np.zeros((1, 3)),
                             np.eye(3)[None], np.array([[0, 0, 1, 1.0]]), z, np.eye(3), "", None, None, None)
    return bake, points


@pytest.mark.parametrize("az,el", [(15.0, 15.0), (100.0, -40.0), (200.0, 70.0), (347.0, 5.0)])
def test_warp_moves_each_texel_by_its_depth_to_the_analytic_position_off_the_grid(az, el):
    from sylva.kernels.warp import splat

    # a point far off the centre plane: a flipped or missing parallax moves it
    # by 2 * depth * sin(angle) (several texels here) in some views
    X = np.array([0.45, -0.3, 0.35])
    bake, points = _point_bake(X)
    back, right, up = _basis(az, el)

    def seen(P, n):        # where the view (az, el) sees the tree-frame point P, in texels of an n grid
        return np.array([(1.0 - P @ up) / 2.0 * n - 0.5, (P @ right + 1.0) / 2.0 * n - 0.5])

    pairs, clamped = viewtex.choose_views(bake, az, el)
    assert len(pairs) == 4 and not clamped
    n = 128                     # the emit's supersample 2
    rows, cols = np.mgrid[0:n, 0:n]
    for node, _ in pairs:       # each corner view's patch, warped alone
        acc, count = np.zeros((n, n, 5)), np.zeros((n, n), np.int32)
        splat(bake.tiles[node], viewtex.paper_t(az, el, node[0] * 30.0, -90.0 + node[1] * 30.0), bake.window,
              acc, count)
        a = acc[..., 3]
        got = np.array([(a * rows).sum(), (a * cols).sum()]) / a.sum()
        # measured: within 0.15 texel of the 64 grid (splats land on half texels)
        assert np.abs(got - seen(points[node], n)).max() / 2 < 0.3, (node, got, seen(points[node], n))
    # the synthesised view: the four patches blended by the views' weights and
    # hole-filled (which grows a patch by a texel on the side it fills: measured
    # up to 0.53 texel of shift), one patch, not four ghosts
    tex, _, _ = viewtex.synthesize(bake, az, el, 64, supersample=2)
    want = sum(w * seen(points[node], 64) for node, w in pairs)
    alpha = tex[..., 3]
    rows, cols = np.mgrid[0:64, 0:64]
    got = np.array([(alpha * rows).sum(), (alpha * cols).sum()]) / alpha.sum()
    assert np.abs(got - want).max() < 1.0, (got, want)
    spread = np.sqrt((alpha * ((rows - got[0]) ** 2 + (cols - got[1]) ** 2)).sum() / alpha.sum())
    assert spread < 2.6, spread


def _plane_bake(normal, offset, res=64, step=30.0):
    """A bake of an opaque tilted disc (the plane normal . P = offset, |P| <
    0.95) coloured by a smooth function of the tree-frame point, each tile made
    from the documented tile convention alone (see _point_bake): (bake, view),
    view(az, el, n) the exact texture of any direction and the points it sees."""
    def colour(P):
        return np.stack([0.5 + 0.4 * np.sin(3 * P[..., 0] + 1), 0.5 + 0.4 * np.cos(2 * P[..., 1] - P[..., 2]),
                         0.4 + 0.3 * np.sin(2 * P[..., 2])], -1)

    def view(az, el, n):
        back, right, up = _basis(az, el)
        c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
        u, v = np.meshgrid(c, -c)                    # row 0 at the top
        q = u[..., None] * right + v[..., None] * up
        lam = (q @ normal - offset) / (normal @ back)  # the ray q - lam back meets the plane
        P = q - lam[..., None] * back
        disc = np.linalg.norm(P, axis=-1) < 0.95
        tile = np.zeros((n, n, 5), np.float32)
        tile[..., :3], tile[..., 3], tile[..., 4] = colour(P) * disc[..., None], disc, lam * disc
        return tile, P

    tiles = {(i, j): view(i * step, -90 + j * step, res)[0] for i in range(int(360 / step))
             for j in range(int(180 / step) + 1)}
    z = np.zeros((res, res), np.float32)
    bake = viewtex.BakedTree("plane", step, step, res, 2.0, np.zeros(3), tiles, z, np.zeros((1, 3)),
                             np.eye(3)[None], np.array([[0, 0, 1, 1.0]]), z, np.eye(3), "", None, None, None)
    return bake, view


@pytest.mark.parametrize("az,el", [(45.0, 15.0), (52.0, 8.0), (35.0, 25.0)])
def test_gather_warp_sees_a_tilted_plane_where_it_is_between_the_baked_views(az, el):
    # the plane's depth in a view changes across the tile by up to 0.8 of its
    # half-width: an unmoved (or wrongly moved) read lands on other points
    normal = np.array([0.97, 0.26, 0.54])
    normal /= np.linalg.norm(normal)
    bake, view = _plane_bake(normal, 0.1)
    want, P = view(az, el, 64)
    core = np.linalg.norm(P, axis=-1) < 0.75          # away from the disc's rim
    errors = {}
    for it in (0, 1, 2):
        tex, pairs, _ = viewtex.synthesize(bake, az, el, 64, supersample=1, warp="gather", iterations=it)
        assert len(pairs) == 4
        np.testing.assert_allclose(tex[core][:, 3], 1.0, atol=1e-5)      # no holes, no ghosts
        errors[it] = (np.abs(tex[core][:, :3] - want[core][:, :3]).max(), np.abs(tex[core][:, 4] - want[core][:, 4]).max())
    # measured: colour 0.0048 / 0.0027 / 0.0011 and depth 0.014 / 0.011 / 0.003 (iterations 1, the three views)
    assert errors[1][0] < 0.01 and errors[1][1] < 0.03, errors
    assert errors[2][1] < 0.01 and errors[2][1] < errors[0][1] / 4, errors


def test_bad_synthesis_options_stop_before_any_work(tmp_path):
    for args, said in ((["--view-error", "0"], "--view-error 0.0"), (["--supersample", "9"], "--supersample 9"),
                       (["--iterations", "-1"], "--iterations -1")):
        bad = run_sylva("emit", SAMPLES / "forest.usda", "--frames", "1", "--bake-dir", tmp_path / "b",
                        "--emit-dir", tmp_path / "e", *args)
        assert bad.returncode == 2 and said in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
        assert not (tmp_path / "b").exists() and not (tmp_path / "e").exists()
    bad = run_sylva("render", SAMPLES / "forest.usda", "--frames", "1", "-o", tmp_path / "r" / "f.####.exr",
                    "--impostor-mode", "paper", "-s", "warp=scatter")
    assert bad.returncode == 2 and "warp='scatter'" in bad.stderr and not (tmp_path / "r").exists(), bad.stderr
