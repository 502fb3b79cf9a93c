"""The blend impostor mode (kernels/blend.py, viewblend.py): per-pixel view
blending of the baked tiles, checked against brute force, the paper's weight
properties and the reference renderer."""
import math
from pathlib import Path

import numpy as np
import pytest

from sylva.io import imageio
from sylva.jobs import bake as bake_mod
from sylva.plugins.impostor import shot as shot_mod
from sylva.scene import fields
from sylva.tools import metrics
from sylva.kernels.blend import bin_spheres, view_nodes
from sylva.kernels.camera import camera_ray
from helpers_stages import stage_with_volumes
from conftest import run_sylva


def test_view_weights_sum_to_one_are_exact_at_nodes_and_continuous():
    rng = np.random.default_rng(3)
    def weights(v, el_lo=-90.0, el_hi=90.0):
        i0, j0, i1, j1, *w, clamped = view_nodes(*v, 30.0, 30.0, 12, 7, el_lo, el_hi, 0)
        out = {}
        for node, wk in zip([(i0, j0), (i0, j1), (i1, j0), (i1, j1)], w):
            out[node] = out.get(node, 0.0) + wk
        return out, clamped
    def unit(az, el):
        a, e = math.radians(az), math.radians(el)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    for node in [(0, 3), (5, 4), (11, 2), (3, 1)]:
        w, _ = weights(unit(node[0] * 30.0, -90.0 + node[1] * 30.0))
        assert w.get(node, 0.0) == pytest.approx(1.0, abs=1e-9), (node, w)
    for _ in range(500):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        w, _ = weights(v)
        assert sum(w.values()) == pytest.approx(1.0, abs=1e-12) and min(w.values()) >= -1e-12
        # a direction 1e-4 rad away (across cell borders and the 360 wrap too) barely changes any weight
        u = v + 1e-4 * np.cross(v, rng.normal(size=3))
        u /= np.linalg.norm(u)
        w2, _ = weights(u)
        if abs(v[2]) < 0.999:    # not at a pole, where azimuth is a convention
            assert max(abs(w.get(k, 0.0) - w2.get(k, 0.0)) for k in {*w, *w2}) < 0.01
    # outside the baked rows: clamped to the nearest one, and said so
    w, clamped = weights(unit(10.0, 75.0), el_lo=-30.0, el_hi=30.0)
    assert clamped and all(j == 4 for _, j in w if w[(_, j)] > 0)


@pytest.mark.parametrize("ortho", [False, True])
def test_screen_bins_hold_every_sphere_a_pixel_ray_meets(ortho):
    """Brute force: every (pixel, sphere) pair whose ray meets the sphere is in
    that pixel's tile list, for spheres in front, around and behind the camera."""
    rng = np.random.default_rng(1)
    cam = np.eye(4)
    cam[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(cam[:3, :3]) < 0:
        cam[:3, 0] *= -1
    cam[:3, 3] = (1.0, 2.0, 3.0)
    forward = -cam[:3, 2]
    n = 120     # many near the camera and off its axis, where a sphere's image is widest
    centres = cam[:3, 3] + forward * rng.uniform(-3, 25, (n, 1)) + rng.normal(scale=6.0, size=(n, 3))
    radius = rng.uniform(0.2, 3.0, n)
    drawn = np.ones(n, np.uint8)
    drawn[::7] = 0
    W, H = 197, 113
    focal, h_ap, v_ap = 35.0, 36.0, 36.0 * H / W
    if ortho:
        h_ap, v_ap = 30.0, 30.0 * H / W
    tile_off, items = bin_spheres(cam, ortho, focal, h_ap, v_ap, 0.0, 0.0, W, H, centres, radius, drawn)
    ntx = (W + 15) // 16
    missing = 0
    for row in range(H):
        for col in range(W):
            o = np.array(camera_ray(cam, ortho, focal, h_ap, v_ap, 0.0, 0.0, (col + 0.5) / W, (row + 0.5) / H))
            oc = centres - o[:3]
            b = oc @ o[3:]
            disc = b * b - (oc * oc).sum(1) + radius ** 2
            hit = (disc > 0) & (b + np.sqrt(np.maximum(disc, 0)) > 0) & (drawn > 0)
            tile = (row // 16) * ntx + col // 16
            listed = set(items[tile_off[tile]:tile_off[tile + 1]].tolist())
            missing += len(set(np.flatnonzero(hit).tolist()) - listed)
    assert missing == 0
    assert not set(items.tolist()) & set(np.flatnonzero(drawn == 0).tolist())


def _cube_stage(tmp_path, az, el, dist=200.0, res=64):
    """A 33^3 grid (8 m) holding only an opaque 2 m cube 2.5 m off the grid's
    centre along x, seen from (az, el) degrees from far away (nearly parallel rays)."""
    d = np.zeros((33, 33, 33), np.float32)
    d[22:31, 12:21, 12:21] = 8.0
    path = fields.write_fields(tmp_path / "cube.npz", {"density": d, "color": np.full(d.shape + (3,), 0.6,
                                                                                    np.float32)},
                               (0, 0, 0), (0.25,) * 3)
    centre = np.array([4.0, 4.0, 4.0])
    a, e = math.radians(az), math.radians(el)
    eye = centre + dist * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    aperture = 15.0 / dist * 50.0
    stage = stage_with_volumes(tmp_path, [(path, d.shape, None)], eye=tuple(eye), target=tuple(centre),
                               sun=(0.3, -0.4, 0.85), res=(res, res), focal=50.0, aperture=aperture)
    out = tmp_path / "cube.usda"
    stage.GetRootLayer().Export(str(out))
    return out


def _blend_alpha(stage_path, bake_dir, iterations):
    job = shot_mod.Shot(stage_path, bake_dir, mode="blend", say=lambda m: None,
                        delegate_settings={"iterations": iterations})
    return job.render(0.0)[0]


def test_parallax_correction_puts_an_off_centre_cube_where_the_reference_sees_it(tmp_path):
    """Halfway between four baked directions, each baked view sees the cube
    elsewhere on its tile (parallax: 2.5 m off the centre). Corrected by the
    baked depth, the four samples agree and the cube lands where the volume
    renderer puts it; uncorrected (0 iterations) the four ghosts blur it."""
    stage = _cube_stage(tmp_path, az=15.0, el=15.0)
    bake_dir = tmp_path / "bake"
    # without parallax (every view read where the ray crosses its own centre plane) the cube is four
    # ghosts: the error is at least 0.02, the bound below is half of that
    bake_mod.bake(stage, "0", bake_dir=bake_dir, out=lambda m: None)
    ref = run_sylva("render", stage, "--method", "volume", "--frames", "0", "-q", "-o", tmp_path / "ref.####.exr",
                    check=0)
    assert ref.returncode == 0
    ref_a = imageio.read_exr(tmp_path / "ref.0000.exr")[0]["A"]
    errs = {}
    for it in (0, 1, 2):
        alpha = _blend_alpha(stage, bake_dir, it)["alpha"]
        errs[it] = float(np.abs(alpha - ref_a).mean())
        ys, xs = np.nonzero(alpha > 0.5)
        ry, rx = np.nonzero(ref_a > 0.5)
        if it:
            assert abs(xs.mean() - rx.mean()) < 0.5 and abs(ys.mean() - ry.mean()) < 0.5, it
    # measured (2026-12-16): 0 corrections 0.0081, 1: 0.0070, 2: 0.0060 (mean |alpha - reference|); each
    # view on its own plane crossing, with no shared start depth: 0.0205, 0.0161, 0.0154
    print("mean |alpha - reference| by iterations", errs)
    assert errs[2] < errs[0] and errs[1] < errs[0] and errs[2] < 0.010, errs


@pytest.mark.parametrize("layout", ["azel", "octahedral"])
@pytest.mark.parametrize("mode", ["blend", "paper"])
def test_both_modes_match_the_reference_off_the_baked_directions(tmp_path, mode, layout):
    """A sample oak seen from between baked directions (azimuth 15, elevation 45
    on the azel grid; inside a cell of the octahedral one too): either mode,
    on either bake layout, stays close to the volume rendering of the same camera."""
    from pxr import Usd

    from test_impostor import _tree_stage
    d = 40.0
    a, e = math.radians(15.0), math.radians(45.0)
    eye = (d * math.cos(e) * math.cos(a), d * math.cos(e) * math.sin(a), 5.0 + d * math.sin(e))
    stage = _tree_stage(tmp_path, "one", [("oak", np.eye(4))], eye, (0, 0, 5.0))
    if layout != "azel":
        opened = Usd.Stage.Open(str(stage))
        prim = opened.DefinePrim("/World/ForestSettings")
        prim.ApplyAPI("SylvaForestAPI")
        prim.GetAttribute("sylva:forest:bakeLayout").Set(layout)
        opened.GetRootLayer().Save()
    got = {}
    for method, extra in (("impostor", ("--impostor-mode", mode)), ("volume", ())):
        run_sylva("render", stage, "--method", method, *extra, "--frames", "0", "-q",
                  "-o", tmp_path / method / "f.####.exr", check=0)
        ch = imageio.read_exr(tmp_path / method / "f.0000.exr")[0]
        got[method] = np.stack([ch[c] for c in "RGB"], -1)
    m = metrics.compare(got["impostor"], got["volume"])
    if layout != "azel":     # the bake really is octahedral
        header = imageio.read_exr(next((tmp_path / "impostor").rglob("*.atlas.exr")))[1]
        assert header["sylva:layout"] == "octahedral", header.get("sylva:layout")
    # measured (2026-12-16): blend FLIP 0.030, paper 0.034 (azel)
    print(mode, layout, m)
    assert m["flip"] < 0.06 and m["mean_abs"] < 0.015, m


def test_impostor_mode_comes_from_the_option_or_the_forest_and_bad_ones_stop(tmp_path, sample_copy, shot_bake):
    from pxr import Usd
    layout = sample_copy / "layout" / "forest_layout.usda"
    stage = Usd.Stage.Open(str(layout))
    forest = stage.GetPrimAtPath("/Forest")
    forest.GetAttribute("sylva:forest:impostorMode").Set("paper")
    stage.GetRootLayer().Save()
    out = tmp_path / "a" / "f.####.exr"
    run_sylva("render", sample_copy / "forest.usda", "--frames", "30", "--res", "64", "36", "-q", "-o", out,
              "--bake-dir", shot_bake, check=0)
    assert imageio.read_exr(tmp_path / "a" / "f.0030.exr")[1]["sylva:impostorMode"] == "paper"
    run_sylva("render", sample_copy / "forest.usda", "--frames", "30", "--res", "64", "36", "-q", "-o", out,
              "--impostor-mode", "blend", "--bake-dir", shot_bake, check=0)
    assert imageio.read_exr(tmp_path / "a" / "f.0030.exr")[1]["sylva:impostorMode"] == "blend"
    forest.GetAttribute("sylva:forest:impostorMode").Set("octahedral")
    stage.GetRootLayer().Save()
    bad = run_sylva("render", sample_copy / "forest.usda", "--frames", "30", "--res", "64", "36", "-q",
                    "-o", tmp_path / "b" / "f.####.exr")
    assert bad.returncode == 2 and "impostorMode" in bad.stderr and "octahedral" in bad.stderr
    assert not list((tmp_path / "b").glob("f.*.exr")) if (tmp_path / "b").exists() else True
    assert Path(out).parent.exists()


def test_interpenetrating_trees_composite_by_depth_in_blend_mode(tmp_path):
    """Two trees whose crowns interpenetrate (the paper bakes such trees
    together): each ray's layers are composited by their own depth, so the
    result stays close to the volume rendering of both."""
    from test_impostor import _render_both, _tree_stage
    shift = np.eye(4)
    shift[:3, 3] = (2.5, 1.5, 0.0)
    stage = _tree_stage(tmp_path, "two", [("oak", np.eye(4)), ("maple", shift)], (22.0, -26.0, 9.0),
                        (1.2, 0.7, 4.5))
    # the reference with the bake's own dome (the per-voxel grid), so what is left is the compositing
    imp, ref = _render_both(tmp_path, stage, "--frames", "0", impostor=("--impostor-mode", "blend"),
                            reference=("-s", "sky_shadows=grid"))
    m = metrics.compare(imp, ref)
    # measured (2026-12-18, against the grid-dome reference): mean_abs 0.00583, FLIP 0.0346; composited
    # in the order the rays enter the trees' spheres instead of by depth: 0.00600, 0.0374 (against the
    # default, converged reference: 0.0089, 0.0467 and 0.0091, 0.0493). Deterministic, so the FLIP bound
    # sits between the two. 2026-12-25, the ground's sky map read in levels (camera.MAX_ANISOTROPY 4):
    # 0.00573, 0.0340 (the finest level everywhere: 0.00565, 0.0333; levels chosen by the footprint's
    # long side alone: 0.00655, 0.0394)
    print("blend, interpenetrating", m)
    assert m["mean_abs"] < 0.0060 and m["flip"] < 0.0360, m


def test_lod_picks_the_coarsest_level_whose_texels_still_cover_a_pixel_or_less():
    """The paper's section 4 rule in the blend mode, from first principles: at the chosen
    mip level a texel spans at most 1 / lod screen pixels at the tree's
    distance, and the next coarser level would span more (or there is none)."""
    from types import SimpleNamespace
    from sylva.method import viewblend
    from sylva.scene import records
    rng = np.random.default_rng(5)
    n = 40
    res, levels, window = 224, 5, 12.0
    to_world = np.tile(np.eye(4), (n, 1, 1))
    to_world[:, :3, 3] = rng.uniform(-300, 300, (n, 3)) + np.array([0.0, 400.0, 0.0])
    packed = SimpleNamespace(inst_proto=np.zeros(n, np.int64), inst_centre=to_world[:, :3, 3].copy(),
                             inst_radius=np.full(n, 5.0), inst_window=np.full(n, window),
                             inst_w2l=np.linalg.inv(to_world)[:, :3, :], inst_local_box=np.tile(
                                 np.array([[-6.0, -6.0, -6.0], [6.0, 6.0, 6.0]]), (n, 1, 1)),
                             proto_resolution=np.array([res]), proto_levels=np.array([levels]))
    cam = records.Camera("/c", np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1]]), 35.0,
                         36.0, 20.25, 0.0, 0.0, 0.1, 1e4, 1280, 720)
    for lod in (1.0, 0.5, 0.25):
        drawn, level, _ = viewblend.frame_instances(packed, cam, lod)
        dist = np.linalg.norm(packed.inst_centre - cam.position, axis=1)
        pixel = dist * cam.h_aperture / cam.focal_length / cam.width       # world size of a pixel there
        texel = window / (res / 2.0 ** level)                              # world size of a texel at the level
        coarser = window / (res / 2.0 ** (level + 1))
        assert np.all((texel <= pixel / lod * (1 + 1e-9)) | (level == 0))
        assert np.all((coarser > pixel / lod) | (level == levels - 1))
        assert drawn.sum() > 5


def _unit(az, el):
    a, e = math.radians(az), math.radians(el)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


@pytest.mark.parametrize("triangle", [0, 1])
def test_view_weights_reproduce_the_direction_and_triangles_use_three_views(triangle):
    """Both weightings interpolate linearly: the weighted mean of the chosen
    nodes' (azimuth, elevation) is the direction's own (a closed form, not the
    kernel's formula); the triangle weighting uses at most three nodes, is
    continuous, and equals the bilinear one on the cell's edges."""
    rng = np.random.default_rng(11)
    step_a, step_e = 30.0, 20.0
    for _ in range(400):
        az, el = rng.uniform(0.0, 359.0), rng.uniform(-89.0, 89.0)
        i0, j0, i1, j1, *w, clamped = view_nodes(*_unit(az, el), step_a, step_e, 12, 10, -90.0, 90.0, triangle)
        nodes = [(i0, j0), (i0, j1), (i1, j0), (i1, j1)]
        # the node's azimuth unwrapped next to az (i1 may be 0 past 330 degrees)
        node_az = [i0 * step_a if i == i0 else i0 * step_a + step_a for i, _ in nodes]
        node_el = [-90.0 + j * step_e for _, j in nodes]
        assert sum(w) == pytest.approx(1.0, abs=1e-12) and min(w) >= -1e-12
        assert np.dot(w, node_az) == pytest.approx(az, abs=1e-7)
        assert np.dot(w, node_el) == pytest.approx(el, abs=1e-7)
        if triangle:
            assert sum(x > 1e-12 for x in w) <= 3
        # on a cell edge (elevation on a row) both weightings agree
        el_row = -90.0 + round((el + 90.0) / step_e) * step_e
        if abs(el_row) < 89.0:
            a = view_nodes(*_unit(az, el_row), step_a, step_e, 12, 10, -90.0, 90.0, triangle)
            b = view_nodes(*_unit(az, el_row), step_a, step_e, 12, 10, -90.0, 90.0, 1 - triangle)
            wa, wb = {}, {}
            for (ii, jj), x in zip([(a[0], a[1]), (a[0], a[3]), (a[2], a[1]), (a[2], a[3])], a[4:8]):
                wa[(ii, jj)] = wa.get((ii, jj), 0.0) + x
            for (ii, jj), x in zip([(b[0], b[1]), (b[0], b[3]), (b[2], b[1]), (b[2], b[3])], b[4:8]):
                wb[(ii, jj)] = wb.get((ii, jj), 0.0) + x
            assert max(abs(wa.get(k, 0.0) - wb.get(k, 0.0)) for k in {*wa, *wb}) < 1e-6
    # continuity across the cell's diagonal
    for t in np.linspace(0.05, 0.95, 7):
        az, el = 60.0 + t * step_a, -10.0 + (1.0 - t) * step_e     # on the diagonal of cell (2, 4)
        ws = []
        for eps in (-1e-6, 1e-6):
            r = view_nodes(*_unit(az + eps, el + eps), step_a, step_e, 12, 10, -90.0, 90.0, 1)
            ws.append(np.asarray(r[4:8]))
        assert np.abs(ws[0] - ws[1]).max() < 1e-4


def _one_tree_shot(tmp_path, eye, settings=None, res=(64, 64)):
    from test_impostor import _tree_stage
    stage = _tree_stage(tmp_path, "one", [("oak", np.eye(4))], eye, (0, 0, 5.0), res=res)
    bake_mod.bake(stage, "0", bake_dir=tmp_path / "bake", out=lambda m: None)
    return shot_mod.Shot(stage, tmp_path / "bake", mode="blend", say=lambda m: None, delegate_settings=settings)


def test_auto_views_go_per_ray_only_for_trees_wider_than_the_threshold(tmp_path):
    """views=auto: a tree whose angular radius is more than ray_cells grid cells
    blends per ray; a far one takes one set of views, around its own
    direction from the eye (the cells checked by azimuth and elevation from
    the geometry)."""
    from sylva.method import viewblend
    job = _one_tree_shot(tmp_path, (60.0, 35.0, 30.0))
    job.render(0.0)
    pk = job.cache.values("blend-tiles")[0][2]
    cam = job.last_scene.camera
    level = np.zeros(len(pk.inst_proto), np.int64)
    step = pk.proto_grid[0, :2].min()
    radius, centre = pk.inst_radius[0], pk.inst_centre[0]
    d = np.linalg.norm(centre - cam.position)
    angle = math.degrees(math.asin(radius / d))        # the tree's angular radius from this eye
    per_ray, views, _ = viewblend.frame_views(pk, cam, level, "auto", 0.99 * angle / step, 1)
    assert per_ray[0] == 1
    per_ray, views, _ = viewblend.frame_views(pk, cam, level, "auto", 1.01 * angle / step, 1)
    assert per_ray[0] == 0
    # the set is the cell around the direction from the tree's grid centre to the eye (an identity transform)
    v = cam.position - pk.proto_centre[0]
    az = math.degrees(math.atan2(v[1], v[0])) % 360.0
    el = math.degrees(math.asin(v[2] / np.linalg.norm(v)))
    az_step, el_step, _, n_el = pk.proto_grid[0, :4]
    w = views[0, 12:16]
    assert w.sum() == pytest.approx(1.0, abs=1e-9)
    cells = set()
    for s, wk in zip(views[0, :4].astype(int), w):
        if wk > 0:
            node = [k for k in range(len(pk.node_slot)) if pk.node_slot[k] == s][0] - int(pk.node_off[0])
            cells.add((node // int(n_el), node % int(n_el)))
    for i, j in cells:
        assert abs(((i * az_step - az + 180.0) % 360.0) - 180.0) <= az_step + 1e-9
        assert abs(-90.0 + j * el_step - el) <= el_step + 1e-9


def test_support_box_cull_changes_no_pixel(tmp_path, monkeypatch):
    """Rays are met with each tree's support box after its sphere, to skip the
    sphere's empty corners: against the sphere alone (the box made huge) every
    pixel is the same, and a box too small (a mutation of it) is not."""
    from sylva.method import viewblend
    eye = (24.0, -20.0, 9.0)
    images = {}
    real = viewblend._support_local
    for name, grow in (("box", 0.0), ("sphere", 1e6), ("small", -0.15)):
        def box(grids, grow=grow):
            b = real(grids)
            size = b[3:] - b[:3]
            return np.concatenate([b[:3] - grow * size, b[3:] + grow * size])
        monkeypatch.setattr(viewblend, "_support_local", box)
        job = _one_tree_shot(tmp_path / name, eye, res=(96, 96))
        images[name] = job.render(0.0)[0]["color"]
    assert np.abs(images["box"] - images["sphere"]).max() < 1e-6
    assert np.abs(images["small"] - images["sphere"]).max() > 0.01


def test_stored_rectangle_reads_equal_reads_of_the_whole_tile():
    """Tiles are stored cut to the box of their non-zero texels plus a ring of
    zeros: bilinear and nearest reads through the rectangle must equal a
    brute-force bilinear of the whole tile (numpy, clamped to its edges) at
    any point, inside, on the ring, beyond it and off the tile."""
    from sylva.method import viewblend
    from sylva.kernels.blend import fetch, plane_sample

    rng = np.random.default_rng(11)
    r = 24
    for case in range(4):
        tile = np.zeros((r, r, viewblend.CHANNELS), np.float32)
        if case == 0:
            tile[7:15, 5:19] = rng.uniform(-1, 1, (8, 14, viewblend.CHANNELS))          # interior blob
        elif case == 1:
            tile[0:6, 18:24] = rng.uniform(0.1, 1, (6, 6, viewblend.CHANNELS))         # touching two edges
        elif case == 2:
            tile[11, 9] = 0.7                                          # one texel
        bits = tile.astype(np.float16).view(np.uint16)
        x0, y0, w, h = viewblend.stored_rect(bits)
        stored = np.ascontiguousarray(bits[y0:y0 + h, x0:x0 + w]).ravel()
        # the cut never drops a non-zero texel
        assert np.count_nonzero(bits & 0x7FFF) == np.count_nonzero(bits[y0:y0 + h, x0:x0 + w] & 0x7FFF)
        full = bits.astype(np.uint16).view(np.float16).astype(np.float64)
        pad = np.concatenate([np.zeros(7, np.uint16), stored])          # a tile not at offset 0
        tex = (pad, viewblend.HALF)
        desc = (7, r, x0, y0, w, h)
        for _ in range(400):
            x, y = rng.uniform(-3, r + 2, 2)
            cx, cy = min(max(x, 0.0), r - 1.0), min(max(y, 0.0), r - 1.0)
            i, j = min(int(cx), r - 2), min(int(cy), r - 2)
            fx, fy = cx - i, cy - j
            want = ((1 - fx) * (1 - fy) * full[j, i] + fx * (1 - fy) * full[j, i + 1]
                    + (1 - fx) * fy * full[j + 1, i] + fx * fy * full[j + 1, i + 1])
            np.testing.assert_allclose(fetch(tex, desc, x, y), want, rtol=0, atol=1e-12)
        # nearest reads on the centre plane of a view straight down the tile's back axis
        basis = np.eye(3)
        for _ in range(200):
            u, v = rng.uniform(-0.6, 0.6, 2)       # plane coordinates, tile width 1
            a, z = plane_sample(tex, desc, basis, 1.0, 5.0, u, v, -1.0, 0.0, 0.0, True)
            col, row = (u + 0.5) * r - 0.5, 0.5 * r - 0.5 - v * r
            if col < -0.5 or row < -0.5 or col > r - 0.5 or row > r - 0.5:
                assert (a, z) == (0.0, 0.0)
            else:
                c, rr = min(int(col + 0.5), r - 1), min(int(row + 0.5), r - 1)
                assert (a, z) == (full[rr, c, 3], full[rr, c, 4])


def _octa_point(v):
    """The octahedral map point of unit v (the standard fold of the lower half), written out here."""
    p = np.asarray(v, np.float64) / np.abs(v).sum()
    if p[2] < 0:
        return np.array([(1 - abs(p[1])) * (1 if p[0] >= 0 else -1), (1 - abs(p[0])) * (1 if p[1] >= 0 else -1)])
    return p[:2]


def _octa_dir(u, w):
    z = 1 - abs(u) - abs(w)
    if z < 0:
        u, w = (1 - abs(w)) * (1 if u >= 0 else -1), (1 - abs(u)) * (1 if w >= 0 else -1)
    v = np.array([u, w, z])
    return v / np.linalg.norm(v)


def test_the_nearest_weighting_takes_the_node_nearest_in_the_grid_of_all_nodes():
    """weights=nearest (2): one node at weight 1, the node of the whole grid
    nearest the direction in (azimuth / step, elevation / step), azimuth
    wrapped (brute force over every node, not the cell's corners), and the
    elevation clamped into the baked rows as the other weightings clamp it."""
    rng = np.random.default_rng(5)
    step_a, step_e, n_az, n_el = 30.0, 20.0, 12, 10
    nodes = [(i, j) for i in range(n_az) for j in range(n_el)]
    for _ in range(500):
        az, el = rng.uniform(0.0, 360.0), rng.uniform(-89.9, 89.9)
        i0, j0, i1, j1, *w, clamped = view_nodes(*_unit(az, el), step_a, step_e, n_az, n_el, -50.0, 70.0, 2)
        assert (i0, j0) == (i1, j1) and w == [1.0, 0.0, 0.0, 0.0]
        e = min(max(el, -50.0), 70.0)

        def dist(node):
            da = abs(az - node[0] * step_a) % 360.0
            return (min(da, 360.0 - da) / step_a) ** 2 + ((e - (-90.0 + node[1] * step_e)) / step_e) ** 2
        best = min(dist(n) for n in nodes)
        assert dist((i0, j0)) <= best + 1e-9
        assert clamped == (el < -50.0 or el > 70.0)


@pytest.mark.parametrize("views", ["tree", "ray"])
def test_the_nearest_view_renders_its_node_and_stays_near_the_reference(tmp_path, views):
    """An oak seen from exactly a baked direction (azimuth 30, elevation 60):
    -s weights=nearest draws the same frame as the triangle weighting (both
    take that one view). Seen from off it (azimuth 24, elevation 52), nearest
    draws another frame than triangle (one view, not three) that stays near
    the volume rendering of the same camera. views=ray: each ray its own
    nearest view (off the centre's direction it need not be the centre's)."""
    from test_impostor import _tree_stage
    d, centre = 40.0, np.array([0.0, 0.0, 5.0])
    got = {}
    for key, az, el in (("on", 30.0, 60.0), ("off", 24.0, 52.0)):
        a, e = math.radians(az), math.radians(el)
        eye = tuple(centre + d * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]))
        stage = _tree_stage(tmp_path / key, "one", [("oak", np.eye(4))], eye, tuple(centre))
        for name, extra in (("nearest", ("-s", "weights=nearest")), ("triangle", ()), ("volume", None)):
            method = ("--method", "volume") if extra is None else ("-s", f"views={views}", *extra)
            run_sylva("render", stage, *method, "--frames", "0", "-q", "--bake-dir", tmp_path / "bake",
                      "-o", tmp_path / key / name / "f.####.exr", check=0)
            ch = imageio.read_exr(tmp_path / key / name / "f.0000.exr")[0]
            got[key, name] = np.stack([ch[c] for c in "RGBA"], -1)
    assert got["on", "nearest"][..., 3].max() > 0.5
    if views == "tree":      # per ray, rays off the centre's direction blend their neighbours
        np.testing.assert_allclose(got["on", "nearest"], got["on", "triangle"], atol=2e-3)
    assert np.abs(got["off", "nearest"] - got["off", "triangle"]).max() > 0.02
    m = metrics.compare(got["off", "nearest"][..., :3], got["off", "volume"][..., :3])
    t = metrics.compare(got["off", "triangle"][..., :3], got["off", "volume"][..., :3])
    print(views, "nearest", m, "triangle", t)
    assert m["flip"] < 0.08 and m["flip"] < 2.0 * t["flip"], (m, t)


@pytest.mark.parametrize("triangle", [0, 1])
def test_octahedral_weights_interpolate_the_map_point_and_are_continuous_over_its_fold(triangle):
    """On the octahedral grid (n = 9) the chosen nodes' map points, weighted,
    give the direction's own map point; a node direction gets its node alone;
    and the blended direction moves continuously, across the lower half's
    fold (where neighbouring map points are far apart) too. The Python grid
    (demand.Grid, the bake's and the paper mode's) picks the same nodes."""
    from sylva.method.demand import Grid

    n = 9
    grid = Grid(layout="octahedral", octa_size=n)
    node_point = lambda i, j: np.array([2.0 * i / (n - 1) - 1.0, 2.0 * j / (n - 1) - 1.0])  # noqa: E731

    def chosen(v):
        i0, j0, i1, j1, *w, clamped = view_nodes(*v, 0.0, 0.0, n, n, -90.0, 90.0, triangle, True)
        assert not clamped
        return [(i0, j0), (i0, j1), (i1, j0), (i1, j1)], np.asarray(w)

    rng = np.random.default_rng(5)
    for _ in range(400):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        nodes, w = chosen(v)
        assert w.sum() == pytest.approx(1.0, abs=1e-12) and w.min() >= -1e-12
        assert all(0 <= i < n and 0 <= j < n for i, j in nodes)
        np.testing.assert_allclose(sum(wk * node_point(*nd) for nd, wk in zip(nodes, w)), _octa_point(v), atol=1e-9)
        if triangle:
            assert (w > 1e-12).sum() <= 3
        else:
            az, el = math.degrees(math.atan2(v[1], v[0])) % 360, math.degrees(math.asin(v[2]))
            mine = {nd: wk for nd, wk in grid.corners(az, el) if wk > 1e-9}
            assert mine.keys() == {nd for nd, wk in zip(nodes, w) if wk > 1e-9}
            assert all(abs(mine[nd] - wk) < 1e-6 for nd, wk in zip(nodes, w) if wk > 1e-9)
        # a direction 1e-5 rad away blends nearly the same directions
        u = v + 1e-5 * np.cross(v, rng.normal(size=3))
        u /= np.linalg.norm(u)
        blend = lambda x: sum(wk * _octa_dir(*node_point(*nd)) for nd, wk in zip(*chosen(x)))  # noqa: E731
        assert np.linalg.norm(blend(u) - blend(v)) < 1e-3
    for i, j in [(4, 4), (0, 0), (2, 7), (8, 3), (5, 1)]:
        nodes, w = chosen(_octa_dir(*node_point(i, j)))
        got = {}
        for nd, wk in zip(nodes, w):
            got[tuple(node_point(*nd))] = got.get(tuple(node_point(*nd)), 0.0) + wk
        # at a node on the fold the same direction is also its mirror node: compare by direction
        weight_at = sum(wk for p, wk in got.items() if np.allclose(_octa_dir(*p), _octa_dir(*node_point(i, j))))
        assert weight_at == pytest.approx(1.0, abs=1e-9), (i, j, got)
    # directions straight across the fold (below the equator, either side of the azimuths where
    # the lower half is cut to fold it out: the map's points there are far apart)
    for az in (0.0, 90.0, 180.0, 270.0):
        a = math.radians(az)
        near = [np.array([math.cos(a + s), math.sin(a + s), -0.3]) for s in (-1e-6, 1e-6)]
        near = [x / np.linalg.norm(x) for x in near]
        blends = [sum(wk * _octa_dir(*node_point(*nd)) for nd, wk in zip(*chosen(x))) for x in near]
        assert np.linalg.norm(blends[0] - blends[1]) < 1e-3
