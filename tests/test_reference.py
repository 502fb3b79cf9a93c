"""The reference renderer against closed forms first, then invariances."""
import math

import numpy as np
import pytest
from pxr import Gf

from sylva.cache import Cache
from sylva.scene import scene_index
from helpers_stages import box_asset, stage_with_volumes

from sylva.render import volume  # noqa: E402  (the reference renderer, a library)


def _render(stage, time=0, **settings):
    scene = scene_index.read_scene(stage, time)
    return volume.render(scene, settings)


def test_uniform_box_face_on_opacity_is_one_minus_exp_tau(tmp_path):
    path, dims = box_asset(tmp_path)          # density 1 over [0, 2]^3
    gamma = 0.7
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(1, 1, 40), target=(1, 1, 0),
                               gamma=gamma, sun=(0, 0, -1))
    out = _render(stage)
    c = out["alpha"].shape[0] // 2
    expected = 1 - math.exp(-gamma * 2.0)
    assert out["alpha"][c, c] == pytest.approx(expected, abs=1e-4)


def test_uniform_box_lit_from_behind_the_camera_has_closed_form_brightness(tmp_path):
    # sun along the view ray: the light at depth s is E exp(-sigma s), scattered
    # by the isotropic phase 1 / (4 pi), so
    # B = c E / (4 pi) int_0^L sigma exp(-2 sigma s) ds = c E (1 - exp(-2 sigma L)) / (8 pi)
    path, dims = box_asset(tmp_path, color=(0.8, 0.6, 0.4))
    gamma, L = 0.5, 2.0
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(1, 1, 60), target=(1, 1, 0),
                               gamma=gamma, sun=(0, 0, 1), sun_intensity=1.0, res=(9, 9))
    fine = _render(stage, step=0.05, light_step=0.05)
    c = 4
    closed = np.array([0.8, 0.6, 0.4]) * (1 - math.exp(-2 * gamma * L)) / (8 * math.pi)
    np.testing.assert_allclose(fine["color"][c, c], closed, rtol=2e-3)
    grid = _render(stage, step=0.05, light_step=0.05, sun_shadows="grid")
    np.testing.assert_allclose(grid["color"][c, c], closed, rtol=2e-3)


def _ramp_value(tmp_path, n, step, shadows="grid"):
    ramp = np.broadcast_to(np.linspace(0.2, 1.8, n, dtype=np.float32)[None, None, :], (n, n, n)).copy()
    spacing = 2.0 / (n - 1)
    from sylva.scene import fields
    path = fields.write_fields(tmp_path / f"ramp{n}.npz", {"density": ramp, "color": np.ones((n, n, n, 3), np.float32)},
                               (0, 0, 0), (spacing,) * 3)
    stage = stage_with_volumes(tmp_path, [], eye=(1, 1, 60), target=(1, 1, 0), sun=(0, 0, 1), res=(9, 9))
    from sylva.scene import authoring
    authoring.define_volume_tree(stage, "/World/Ramp", str(path), (np.zeros(3), np.full(3, 2.0)), 0.5)
    return _render(stage, step=step, light_step=step, sun_shadows=shadows)["color"][4, 4, 0]


def test_brightness_converges_as_the_step_and_grid_shrink(tmp_path):
    # density ramp along z, view and sun both along z: the continuous model gives
    # B = int sigma exp(-2 tau) dz / (4 pi) = (1 - exp(-2 tau_total)) / (8 pi), tau_total = 1
    closed = (1 - math.exp(-2.0)) / (8 * math.pi)
    values = [_ramp_value(tmp_path, 9, s) for s in (0.8, 0.4, 0.2, 0.1)]
    diffs = np.abs(np.diff(values))
    assert diffs[0] > diffs[1] > diffs[2]          # converges in the step
    coarse = abs(values[-1] - closed)
    fine = abs(_ramp_value(tmp_path, 17, 0.1) - closed)
    assert coarse < 1e-2 * closed                  # what is left is the light grid's
    assert fine < 0.4 * coarse                     # interpolation, and it goes as h^2
    # shadow rays from the camera samples leave no interpolation: converged on the coarse grid
    exact = _ramp_value(tmp_path, 9, 0.1, "exact")
    assert abs(exact - closed) < 0.25 * coarse


def test_skipping_and_early_termination_change_no_pixel(tmp_path):
    d = np.zeros((24, 24, 24), np.float32)
    d[4:9, 6:12, 3:20] = 2.0
    d[15:20, 12:18, 8:14] = 6.0
    path, dims = box_asset(tmp_path, density=d)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(14, -9, 9), target=(3, 3, 2.5),
                               sun=(0.3, -0.5, 0.8), sky=(0.3, 0.4, 0.5), ground=True, res=(40, 40),
                               aperture=36.0, focal=30.0)
    fast = _render(stage)
    slow = _render(stage, skip_empty=False, min_transmittance=0.0)
    assert fast["stats"]["samples"] < slow["stats"]["samples"]
    np.testing.assert_allclose(fast["color"], slow["color"], atol=1e-4)
    np.testing.assert_allclose(fast["alpha"], slow["alpha"], atol=1e-4)


def test_two_instances_render_as_two_copies(tmp_path):
    d = np.zeros((12, 12, 12), np.float32)
    d[3:9, 3:9, 0:10] = 1.0
    path, dims = box_asset(tmp_path, density=d, color=(0.3, 0.7, 0.2))
    copy, _ = box_asset(tmp_path, name="copy", density=d, color=(0.3, 0.7, 0.2))
    shift = Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(4, 0, 0))
    args = dict(eye=(3.5, -14, 6), target=(3.5, 1.5, 1.2), sun=(0.4, -0.3, 0.8), sky=(0.2, 0.2, 0.3),
                ground=True, res=(48, 32), aperture=36.0, focal=35.0)
    a = _render(stage_with_volumes(tmp_path, [(path, dims, None), (path, dims, shift)], **args))
    b = _render(stage_with_volumes(tmp_path, [(path, dims, None), (copy, dims, shift)], **args))
    np.testing.assert_allclose(a["color"], b["color"], atol=1e-6)


def test_rotating_tree_camera_and_sun_together_leaves_the_image(tmp_path):
    from sylva.scene import trees, fields
    spec = trees.TreeSpec("oak", 2, (24, 24, 24), 6.0)
    g = trees.generate(spec)
    path = fields.write_fields(tmp_path / "oak.npz", g, (0, 0, 0), (0.25,) * 3)   # 0.25 = 6/23 approx.
    dims = g["density"].shape
    def stage_at(angle):
        R = Gf.Matrix4d(1.0).SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), angle))
        rot = lambda v: np.asarray(R.TransformDir(Gf.Vec3d(*v)))
        centre = np.array([2.875, 2.875, 2.5])
        eye = rot(centre + np.array([0, -15, 4]) - np.array([0, 0, 0]))
        return stage_with_volumes(tmp_path, [(path, dims, R)], eye=tuple(eye), target=tuple(rot(centre)),
                                  sun=tuple(rot((0.5, -0.6, 0.6))), sky=(0.2, 0.25, 0.3), res=(40, 40),
                                  aperture=36.0, focal=40.0)
    a = _render(stage_at(0.0))
    b = _render(stage_at(37.0))
    assert a["alpha"].mean() > 0.1
    rel = np.sqrt(np.mean((a["color"] - b["color"]) ** 2)) / np.sqrt(np.mean(a["color"] ** 2))
    assert rel < 0.01


def test_shadow_falls_where_the_sun_says_and_shadowed_tree_is_darker(tmp_path):
    d = np.zeros((9, 9, 9), np.float32)
    d[2:7, 2:7, 2:7] = 8.0                       # opaque cube over [0.5, 1.5]^3 (+ soft edge)
    path, dims = box_asset(tmp_path, density=d, color=(0.9, 0.9, 0.9))
    lift = Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(0, 0, 2.0))   # cube over z in [2.5, 3.5]
    sun = np.array([1.0, 0.0, 1.0]) / math.sqrt(2)             # 45 degrees from +x
    stage = stage_with_volumes(tmp_path, [(path, dims, lift)], eye=(1.0, 1.0, 30.0), target=(1.0, 1.0, 0.0),
                               sun=tuple(sun), sky=(0.0, 0.0, 0.0), ground=True, res=(81, 81),
                               aperture=20.0, focal=50.0)
    out = _render(stage)
    scene = scene_index.read_scene(stage, 0)
    cam = scene.camera
    # ground point under the cube's centre shifted by height / tan(45) = 3 along -x
    def pixel(x, y):
        half = 30.0 * (cam.h_aperture / 2) / cam.focal_length
        col = int((x - 1.0 + half) / (2 * half) * cam.width)
        row = int((1.0 - (y - 1.0) / half) / 2 * cam.height)
        return out["color"][row, col, 0]
    shadowed = pixel(1.0 - 3.0, 1.0)
    lit = pixel(1.0 + 3.0, 1.0)
    # Lambert: albedo 1 under irradiance 1 at 45 degrees gives cos(45) / pi
    assert lit == pytest.approx(math.cos(math.pi / 4) / math.pi, rel=1e-3)
    assert shadowed < 0.05 * lit
    # a second cube in the first one's shadow is darker than the first
    side = Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(-2.0, 0, 0.0))
    stage2 = stage_with_volumes(tmp_path, [(path, dims, lift), (path, dims, side)], eye=(0.0, -30.0, 3.0),
                                target=(0.0, 0.0, 2.0), sun=tuple(sun), sky=(0.0, 0.0, 0.0), res=(60, 30),
                                aperture=10.0, focal=50.0)
    s2 = scene_index.read_scene(stage2, 0)
    forest = volume.prepare(s2)
    n0 = forest.proto_npts[0]
    # channel 0 of the per-voxel light: the optical depth to the sun
    lit_cube = np.exp(-forest.light[forest.light_off[0]:forest.light_off[0] + 2 * n0:2].reshape(dims))
    shaded_cube = np.exp(-forest.light[forest.light_off[1]:forest.light_off[1] + 2 * n0:2].reshape(dims))
    assert shaded_cube[2:7, 2:7, 6].mean() < 0.2 * lit_cube[2:7, 2:7, 6].mean()


@pytest.mark.slow
def test_sample_forest_frame_is_converged_in_the_step():
    from conftest import SAMPLES

    # at 160x90: the relative RMSE between the steps is 0.00142 there as at 320x180 (measured), in 60%
    # of the time (the light, made once, is most of it)
    scene = scene_index.read_scene(scene_index.open_stage(SAMPLES / "forest.usda"), 55, resolution=(160, 90))
    light = Cache()  # the step is the camera march's: both frames read one light (made once)
    a = volume.render(scene, {"step": 0.5}, cache=light)["color"]
    b = volume.render(scene, {"step": 0.25}, cache=light)["color"]
    rel_rmse = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2))
    assert rel_rmse < 0.005, rel_rmse


def _hidden_row(tmp_path):
    """Five boxes seen from y = -12: A, dense, hides B (half its size, behind it);
    C, thin (optical depth ~1), shows D behind it; E is far outside the frustum.
    Ground and dome, so the surfaces' sky map is read too."""
    dense, dims = box_asset(tmp_path, name="dense", value=50.0)
    thin, _ = box_asset(tmp_path, name="thin", value=0.5)
    m = lambda s, t: Gf.Matrix4d(Gf.Vec4d(s, s, s, 1)).SetTranslateOnly(Gf.Vec3d(*t))   # noqa: E731
    boxes = [(dense, dims, m(1, (0, 0, 0))), (dense, dims, m(0.5, (0.5, 4, 0.5))), (thin, dims, m(1, (3, 0, 0))),
             (dense, dims, m(1, (3, 4, 0))), (dense, dims, m(1, (-40, 0, 0)))]
    stage = stage_with_volumes(tmp_path, boxes, eye=(2.5, -12.0, 1.0), target=(2.5, 0.0, 1.0), sun=(0.4, -0.3, 1.0),
                               sky=(0.3, 0.4, 0.5), ground=True, res=(40, 24), focal=50.0, aperture=30.0)
    return scene_index.read_scene(stage, 0)


def test_a_frame_makes_the_light_of_what_it_can_see_and_renders_as_with_the_whole_forest(tmp_path):
    """The reference makes the per-voxel light of the trees a frame's rays can reach
    and the ground's sky-map tiles they hit (kernels/probe), not the whole forest's:
    the hidden box and the one outside the frustum get none, the one seen through a
    thin box does, and the frame is bit for bit the frame rendered with the light
    of every tree and every texel (made first, in the same cache)."""
    scene = _hidden_row(tmp_path)
    settings = {"light_step": 1.0}
    seen = volume.render(scene, settings, cache=Cache())
    whole = Cache()
    volume.prepare(scene, settings, whole, seen=False)
    (pool, tiles), = whole.values("light")
    assert pool.have().all() and tiles.tiles_done() == tiles.tiles_total()
    full = volume.render(scene, settings, cache=whole)
    for k in ("color", "alpha", "depth"):
        assert np.array_equal(seen[k], full[k]), k
    assert not np.isnan(seen["color"]).any()
    st = seen["stats"]
    assert st["lit_instances"] == 3            # A, C and D: not B (hidden), not E (outside)
    assert 0 < st["sky_tiles"] < st["sky_tiles_total"]
    # a second frame of the job makes nothing more for the same view
    cache = Cache()
    volume.render(scene, settings, cache=cache)
    again = volume.render(scene, settings, cache=cache)["stats"]
    assert again["lit_new"] == 0 and again["sky_tiles"] == st["sky_tiles"]


def test_the_sky_tiles_made_for_points_hold_every_texel_their_bilinear_reads_touch(tmp_path):
    """SkyTiles.ensure makes the tiles a bilinear read at each point touches: the four
    texels around it, found here from the map's own layout row (origin, axes, step),
    many points at the seams between tiles, are all made (not NaN); tiles far from
    every point are not."""
    from sylva.method import packing

    scene = _hidden_row(tmp_path)
    forest = packing.pack(scene)
    packing.attach_meshes(forest, scene)
    tiles = packing.SkyTiles(forest, forest.min_spacing, True, 8, 2 * forest.min_spacing,
                             packing.SKY_REACH * packing.trees_extent(forest))
    row = tiles.groups[0]
    o, u, v = row[0:3], row[3:6], row[6:9]
    u0, v0, step = row[9:12]
    nu, nv, off = int(row[12]), int(row[13]), int(row[14])
    assert nu > 2 * packing.SKY_TILE and nv > 2 * packing.SKY_TILE
    rng = np.random.default_rng(3)
    seam = packing.SKY_TILE * rng.integers(1, nu // packing.SKY_TILE, 40) - 1 + rng.random(40) * 2
    fu = np.concatenate([rng.random(60) * (nu // 3), seam])
    fv = np.concatenate([rng.random(60) * (nv // 3), seam[::-1] % (nv // 3)])
    pts = o + (u0 + fu * step)[:, None] * u + (v0 + fv * step)[:, None] * v
    tiles.ensure(forest, pts, np.zeros(len(pts), np.int64))
    i, j = np.floor(fu).astype(int), np.floor(fv).astype(int)
    for di in (0, 1):
        for dj in (0, 1):
            texel = off + np.minimum(i + di, nu - 1) * nv + np.minimum(j + dj, nv - 1)
            assert not np.isnan(tiles.sky_map[texel, 0]).any(), (di, dj)
    assert tiles.tiles_done() < tiles.tiles_total()
    made = tiles.sky_map[~np.isnan(tiles.sky_map[:, 0]), 0]
    assert made.size and (made > 0).all() and (made <= 1 + 1e-6).all()     # visibilities
