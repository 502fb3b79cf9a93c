"""The bake stage: tiles equal the reference, depth at half opacity, demand,
and a cache that is never trusted when it should not be."""
import dataclasses
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from sylva import registry
from sylva.io import bakecache, imageio
from sylva.method import demand
from sylva.scene import authoring, scene_index
from sylva.plugins import bake as bake_plugin
from helpers_stages import box_asset, stage_with_volumes
from conftest import SAMPLES, run_sylva

volume = registry.load("volume", "delegate")


def _atlas_tile(path, k, res):
    chans, attrs = imageio.read_exr(path)
    cols = int(attrs["sylva:columns"])
    r, c = divmod(k, cols)
    sl = (slice(r * res, (r + 1) * res), slice(c * res, (c + 1) * res))
    return {n: v[sl] for n, v in chans.items()}, attrs


def _context(scene, tmp_path, **kw):
    return bake_plugin.BakeContext(scene=scene, grid=demand.Grid(30, 30), bake_dir=tmp_path / "bake", **kw)


def _demand(scene, nodes, texel):
    d = demand.PrototypeDemand(0, scene.prototypes[0].asset or "tree", nodes=set(nodes), finest_texel=texel)
    d.sun_local = scene.sun.direction
    return d


def _ortho_reference(stage, scene, res, node_dir, meshes, settings, sun_off=False):
    centre, radius = scene.prototypes[0].bounding_sphere
    basis = bake_plugin.tile_basis(*node_dir)
    cam = UsdGeom.Camera.Define(stage, "/Ortho")
    cam.ClearXformOpOrder()           # called again for another light of the same view
    cam.CreateProjectionAttr("orthographic")
    cam.CreateHorizontalApertureAttr(2 * radius * 10)
    cam.CreateVerticalApertureAttr(2 * radius * 10)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.0, 1e6))
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = basis, centre + basis[:, 2] * (radius + 10.0)
    cam.AddTransformOp().Set(Gf.Matrix4d(m.T.tolist()))
    ref_scene = scene_index.read_scene(stage, 0, camera="/Ortho", resolution=(res, res))
    if not meshes:
        ref_scene = dataclasses.replace(ref_scene, meshes=())
    if sun_off:         # the dome's light alone: the sun's irradiance 0
        ref_scene = dataclasses.replace(ref_scene, sun=dataclasses.replace(ref_scene.sun,
                                                                           irradiance=np.zeros(3)))
    return volume.render(ref_scene, settings)


@pytest.mark.parametrize("sky", [False, True])
def test_fixed_direction_tile_equals_the_orthographic_reference(tmp_path, sky):
    from sylva.scene import fields, trees

    g = trees.generate(trees.TreeSpec("maple", 4, (20, 20, 20), 5.0))
    path = fields.write_fields(tmp_path / "maple.npz", g, (0, 0, 0), (0.25,) * 3)
    # the bake stands the tree on level ground at its local z = 0: so does the reference
    stage = stage_with_volumes(tmp_path, [(path, (20, 20, 20), None)], eye=(30, 0, 2), target=(0, 0, 2),
                               sun=(0.3, 0.5, 0.8), sky=(0.2, 0.3, 0.4) if sky else (0, 0, 0), ground=sky,
                               ground_size=2e6)
    scene = scene_index.read_scene(stage, 0)
    node = (2, 4)                                    # azimuth 60, elevation +30
    d = _demand(scene, [node], texel=0.1)
    ctx = _context(scene, tmp_path)
    result = bake_plugin.run(ctx, d)
    res = result.resolution
    tile, attrs = _atlas_tile(result.paths.atlas, 0, res)
    # the reference with the bake's settings: the same tree on a stage with an
    # orthographic camera on that direction
    ref = _ortho_reference(stage, scene, res, (60.0, 30.0), meshes=sky, settings=ctx.settings)
    rgb = np.stack([tile["R"], tile["G"], tile["B"]], -1)
    assert tile["A"].max() > 0.5
    if not sky:
        # the atlas holds half floats: equal to the reference within their rounding (2^-11 relative)
        np.testing.assert_allclose(tile["A"], ref["alpha"], atol=1e-4, rtol=2.0 ** -11)
        np.testing.assert_allclose(rgb, ref["color"], atol=1e-4, rtol=2.0 ** -11)
        return
    # under the dome the reference shows the ground behind the tree: compare
    # where the tree is opaque (the ground adds at most (1 - alpha) * its radiance)
    opaque = tile["A"] > 0.999
    assert opaque.sum() > 20
    np.testing.assert_allclose(rgb[opaque], ref["color"][opaque], atol=1e-3, rtol=2.0 ** -10)
    # the sky channel, the colour's dome share (summed in the same march as the colour), is the
    # reference lit by the dome alone: a render of its own with the sun's irradiance 0
    dome = _ortho_reference(stage, scene, res, (60.0, 30.0), meshes=True, settings=ctx.settings, sun_off=True)
    share = np.stack([tile["sky.R"], tile["sky.G"], tile["sky.B"]], -1)
    assert share[opaque].mean() > 0.05 * rgb[opaque].mean() and (share <= rgb + 1e-3).all()
    np.testing.assert_allclose(share[opaque], dome["color"][opaque], atol=1e-3, rtol=2.0 ** -10)


def test_depth_of_a_uniform_slab_is_where_opacity_reaches_half_its_final_value(tmp_path):
    path, dims = box_asset(tmp_path)                     # density 1 over [0, 2]^3
    gamma = 0.6
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(30, 1, 1), target=(1, 1, 1), gamma=gamma)
    scene = scene_index.read_scene(stage, 0)
    result = bake_plugin.run(_context(scene, tmp_path), _demand(scene, [(0, 3)], texel=0.05))  # from +x
    res = result.resolution
    tile, _ = _atlas_tile(result.paths.atlas, 0, res)
    c = res // 2
    sigma, L = gamma, 2.0
    final = 1 - math.exp(-sigma * L)
    s_half = -math.log(1 - final / 2) / sigma          # from the entry face at x = 2
    assert tile["A"][c, c] == pytest.approx(final, abs=1e-4)
    assert tile["Z"][c, c] == pytest.approx(s_half - 1.0, abs=1e-4)   # from the centre plane x = 1
    assert tile["Z"][0, 0] == 0.0 and tile["A"][0, 0] == 0.0          # empty corner


def test_low_camera_bakes_nothing_above_its_cell_plus_margin():
    stage = scene_index.open_stage(SAMPLES / "single_tree.usda")      # orbit at 15 degrees
    from sylva.jobs import bake

    scene, grid, demands = bake.analyse(stage, [float(f) for f in range(1, 49)])
    nodes = demands[0].nodes
    elevations = {grid.node_direction(i, j)[1] for i, j in nodes}
    assert max(elevations) == 60.0 and min(elevations) == -30.0      # cell 0..30, one cell of margin
    assert len({i for i, _ in nodes}) == 12                          # the orbit sweeps every azimuth


def test_far_only_camera_bakes_at_low_resolution(tmp_path):
    path, dims = box_asset(tmp_path, n=33, spacing=1 / 16)
    near = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(12, 1, 1), target=(1, 1, 1),
                              res=(640, 480), aperture=36.0, focal=35.0)
    far = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(400, 1, 1), target=(1, 1, 1),
                             res=(640, 480), aperture=36.0, focal=35.0)
    def res_of(stage):
        scene = scene_index.read_scene(stage, 0)
        d = demand.analyse(scene, [scene.camera], demand.Grid())[0]
        return bake_plugin.resolution_for(_context(scene, tmp_path), d)
    assert res_of(far) == 16 and res_of(near) > 4 * res_of(far)


def _forest_on(stage, name, value):
    """sylva:forest:NAME on a forest settings prim of an open stage."""
    prim = stage.DefinePrim("/World/ForestSettings")
    prim.ApplyAPI("SylvaForestAPI")
    prim.GetAttribute(f"sylva:forest:{name}").Set(value)


@pytest.mark.parametrize("texels", [None, 2.0, 1.0, 0.5])
def test_texels_per_voxel_caps_the_tile_at_that_many_texels_a_voxel(tmp_path, texels):
    """A camera so near that its pixels ask for more than the voxels hold: the
    tile is capped at texelsPerVoxel texels a voxel across the bounding
    sphere's diameter (the default 2), rounded up to 8 texels (a closed form of
    the grid's spacing and the sphere)."""
    path, dims = box_asset(tmp_path, n=33, spacing=1 / 16)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(5, 1, 1), target=(1, 1, 1),
                               res=(1280, 960), aperture=36.0, focal=35.0)
    if texels is not None:
        _forest_on(stage, "texelsPerVoxel", texels)
    scene = scene_index.read_scene(stage, 0)
    d = demand.analyse(scene, [scene.camera], demand.Grid())[0]
    _, radius = scene.prototypes[0].bounding_sphere
    per_voxel = 2.0 if texels is None else texels
    want = 8 * math.ceil(math.ceil(2 * radius * 16 * per_voxel - 1e-9) / 8)
    assert bake_plugin.resolution_for(_context(scene, tmp_path), d) == min(256, max(16, want))


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_texels_per_voxel_stops_the_render_before_any_work(tmp_path, value):
    path, dims = box_asset(tmp_path, n=9)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(6, -5, 4), target=(1, 1, 1), res=(16, 16))
    _forest_on(stage, "texelsPerVoxel", value)
    stage.GetRootLayer().Export(str(tmp_path / "s.usda"))
    proc = run_sylva("render", tmp_path / "s.usda", "--frames", "0", "--bake-dir", tmp_path / "bake",
                     "-o", tmp_path / "o.####.exr")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "sylva:forest:texelsPerVoxel" in lines[0], proc.stderr
    assert not (tmp_path / "bake").exists() and not list(tmp_path.glob("o.*"))


def _bake_cli(stage, bake_dir, *extra):
    return run_sylva("bake", stage, "--frames", "1:48x12", "--bake-dir", bake_dir, "--max-resolution", "32",
                     *extra, check=0)


def _snapshot(folder):
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in folder.rglob("*") if p.is_file()}


def test_cache_second_run_is_a_no_op_and_corruption_or_sun_change_rebakes(sample_copy, tmp_path):
    stage, bake_dir = sample_copy / "single_tree.usda", tmp_path / "bake"
    first = _bake_cli(stage, bake_dir)
    assert "oak: baked" in first.stdout
    before = _snapshot(bake_dir / "oak")
    second = _bake_cli(stage, bake_dir)
    assert "oak: up to date" in second.stdout and _snapshot(bake_dir / "oak") == before
    atlas = bake_dir / "oak" / "oak.atlas.exr"
    data = atlas.read_bytes()
    atlas.write_bytes(data[:len(data) // 2])                  # truncated by a bad copy
    third = _bake_cli(stage, bake_dir)
    assert "oak: baked (oak.atlas.exr altered or truncated)" in third.stdout
    shot = Usd.Stage.Open(str(stage))
    sun = shot.GetPrimAtPath("/Lights/Sun")
    sun.GetAttribute("xformOp:transform").Set(authoring.sun_rotation(100.0, 50.0))
    shot.Save()
    fourth = _bake_cli(stage, bake_dir)
    assert "oak: baked (inputs changed)" in fourth.stdout
    assert "oak: baked (forced)" in _bake_cli(stage, bake_dir, "--force").stdout


def test_changed_volume_rebakes_only_its_tree(sample_copy, tmp_path):
    stage, bake_dir = sample_copy / "forest.usda", tmp_path / "bake"
    run_sylva("bake", stage, "--frames", "55", "--bake-dir", bake_dir, "--max-resolution", "16",
              "--azimuth-step", "90", "--elevation-step", "90", check=0)
    from sylva.scene import fields
    f = sample_copy / "assets/trees/pine/pine.vti"
    d, c = fields.read_field(f, "density"), fields.read_field(f, "color")
    fields.write_fields(f, {"density": d.data * 1.1, "color": c.data}, d.origin, d.spacing)
    out = run_sylva("bake", stage, "--frames", "55", "--bake-dir", bake_dir, "--max-resolution", "16",
                    "--azimuth-step", "90", "--elevation-step", "90", check=0).stdout
    lines = dict(l.split(":", 1) for l in out.splitlines())
    assert lines["pine"].startswith(" baked (inputs changed)")
    assert all(v.startswith(" up to date") for k, v in lines.items() if k != "pine")


def test_bake_killed_part_way_leaves_nothing_trusted(sample_copy, tmp_path):
    stage = sample_copy / "single_tree.usda"
    for attempt in range(3):
        bake_dir = tmp_path / f"bake{attempt}"
        proc = subprocess.Popen([sys.executable, "-m", "sylva", "bake", str(stage), "--frames", "1:48",
                                 "--bake-dir", str(bake_dir), "--max-resolution", "128"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        atlas = bake_dir / "oak" / "oak.atlas.exr"
        deadline = time.time() + 300
        while not atlas.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        paths = bakecache.BakePaths(bake_dir / "oak", "oak")
        if not paths.layer.exists():
            break
    assert atlas.exists() and not paths.layer.exists()
    # whatever was left, a new run does not trust it and bakes again
    rerun = run_sylva("bake", stage, "--frames", "1:48", "--bake-dir", bake_dir, "--max-resolution", "128", check=0)
    assert "oak: baked (no bake layer)" in rerun.stdout
    assert bakecache.trusted(paths, bakecache.read_layer(paths)["attrs"]["sylva:bake:contentHash"])[0]


def test_concurrent_farm_tasks_per_asset(sample_copy, tmp_path):
    stage, bake_dir = sample_copy / "forest.usda", tmp_path / "bake"
    args = ["--frames", "55", "--bake-dir", str(bake_dir), "--max-resolution", "16", "--azimuth-step", "90",
            "--elevation-step", "90"]
    procs = [subprocess.Popen([sys.executable, "-m", "sylva", "bake", str(stage), "--asset", name, *args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name in ("oak", "pine", "oak")]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    check = run_sylva("bake", stage, *args, check=0).stdout
    assert check.count("up to date") == 2 and check.count("baked") == 6     # the other six trees
    overlay = Usd.Stage.Open(str(stage))
    overlay.GetRootLayer().subLayerPaths.append(str(bake_dir / "forest.bake.usda"))
    for name in ("oak", "pine"):
        prim = overlay.GetPrimAtPath(f"/World/Forest/Prototypes/{name}")
        assert prim.HasAPI("SylvaBakeCacheAPI")
        assert prim.GetAttribute("sylva:bake:atlas").Get().resolvedPath.endswith(f"{name}.atlas.exr")


def test_explain_prints_the_demand_and_bakes_nothing(tmp_path):
    out = run_sylva("bake", SAMPLES / "forest.usda", "--frames", "1:120", "--explain", "--bake-dir",
                    tmp_path / "bake", check=0).stdout
    assert "oak:" in out and "directions" in out and "elevation" in out and "tile " in out
    assert not (tmp_path / "bake").exists()


def test_bad_bake_input(tmp_path):
    bad = run_sylva("bake", SAMPLES / "forest.usda", "--asset", "baobab", "--bake-dir", tmp_path)
    assert bad.returncode == 2 and "baobab" in bad.stderr and "known: oak" in bad.stderr
    bad = run_sylva("bake", SAMPLES / "forest.usda", "--azimuth-step", "7", "--bake-dir", tmp_path)
    assert bad.returncode == 2 and "azimuth step 7" in bad.stderr
    for name, value, said in (("sylva:forest:bakeLayout", "cubemap", "bakeLayout 'cubemap'"),
                              ("sylva:forest:octahedralSize", 2, "octahedralSize 2")):
        stage = tmp_path / f"{name.split(':')[-1]}.usda"
        _forest_attr(stage, name, value, base=SAMPLES / "forest.usda")
        bad = run_sylva("bake", stage, "--bake-dir", tmp_path / "b")
        assert bad.returncode == 2 and said in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
        assert not (tmp_path / "b").exists() or not any((tmp_path / "b").rglob("*.exr"))


def _forest_attr(file, name, value, base=None):
    """Set a SylvaForestAPI attribute: on a layer over `base` written to file,
    or in file itself; on its forest prim, or a settings prim if it has none."""
    from pxr import Sdf

    if base is not None:
        layer = Sdf.Layer.CreateNew(str(file))
        layer.subLayerPaths.append(str(base))
        layer.Save()
    stage = Usd.Stage.Open(str(file))
    prim = next((p for p in stage.Traverse() if p.HasAPI("SylvaForestAPI")), None)
    if prim is None:
        prim = stage.DefinePrim("/ForestSettings")
        prim.ApplyAPI("SylvaForestAPI")
    prim.GetAttribute(name).Set(value)
    stage.GetRootLayer().Save()


# -- the cache against a change of each input it hashes ----------------------------------------------------------

_QUICK = ["--frames", "1", "--max-resolution", "16", "--azimuth-step", "90", "--elevation-step", "90"]


@pytest.fixture(scope="module")
def quick_bake(tmp_path_factory):
    """The sample oak baked small (a few tiles of 16^2), once, to change in copies."""
    import shutil

    root = tmp_path_factory.mktemp("quick")
    shutil.copytree(SAMPLES, root / "s", ignore=shutil.ignore_patterns("render", "bake", "emit"))
    run_sylva("bake", root / "s" / "single_tree.usda", "--bake-dir", root / "bake", *_QUICK, check=0)
    return root


def _field(s, scale_density=1.0, scale_color=1.0):
    from sylva.scene import fields

    f = s / "assets/trees/oak/oak.vti"
    d, c = fields.read_field(f, "density"), fields.read_field(f, "color")
    fields.write_fields(f, {"density": d.data * scale_density, "color": c.data * scale_color}, d.origin, d.spacing)


def _attr(file, prim, name, value):
    stage = Usd.Stage.Open(str(file))
    stage.GetPrimAtPath(prim).GetAttribute(name).Set(value)
    stage.GetRootLayer().Save()


_CHANGES = {
    "density": (lambda s: _field(s, scale_density=1.1), []),
    "color": (lambda s: _field(s, scale_color=0.9), []),
    "gamma": (lambda s: _attr(s / "assets/trees/oak/oak.payload.usda", "/oak/volume", "sylva:gamma", 3.0), []),
    "shading": (lambda s: _attr(s / "assets/trees/oak/oak.payload.usda", "/oak/volume", "sylva:shading",
                                "henyeyGreenstein"), []),
    "albedo": (lambda s: _attr(s / "assets/trees/oak/oak.payload.usda", "/oak/volume", "sylva:albedo",
                               Gf.Vec3f(0.8, 0.8, 0.8)), []),
    "sun direction": (lambda s: _attr(s / "single_tree.usda", "/Lights/Sun", "xformOp:transform",
                                      authoring.sun_rotation(100.0, 50.0)), []),
    "sun intensity": (lambda s: _attr(s / "single_tree.usda", "/Lights/Sun", "inputs:intensity", 7.0), []),
    "sky": (lambda s: _attr(s / "single_tree.usda", "/Lights/Sky", "inputs:intensity", 0.5), []),
    "grid": (None, ["--azimuth-step", "45"]),
    "layout": (lambda s: _forest_attr(s / "single_tree.usda", "sylva:forest:bakeLayout", "octahedral"), []),
    "resolution": (None, ["--max-resolution", "24"]),
}


@pytest.mark.parametrize("change", list(_CHANGES))
def test_a_change_of_any_hashed_input_rebakes_and_then_the_bake_is_current(quick_bake, tmp_path, change):
    import shutil

    shutil.copytree(quick_bake, tmp_path / "c")
    s, bake_dir = tmp_path / "c" / "s", tmp_path / "c" / "bake"
    same = run_sylva("bake", s / "single_tree.usda", "--bake-dir", bake_dir, *_QUICK, check=0)
    assert "oak: up to date" in same.stdout
    mutate, extra = _CHANGES[change]
    if mutate:
        mutate(s)
    args = [*_QUICK, *extra]                       # later options win
    changed = run_sylva("bake", s / "single_tree.usda", "--bake-dir", bake_dir, *args, check=0)
    assert "oak: baked (inputs changed)" in changed.stdout, changed.stdout
    again = run_sylva("bake", s / "single_tree.usda", "--bake-dir", bake_dir, *args, check=0)
    assert "oak: up to date" in again.stdout


@pytest.mark.parametrize("change", ["cells", "step", "light_step", "sky_directions", "sun_shadows", "format",
                                    "code"])
def test_settings_format_version_and_code_are_part_of_the_bake_key(tmp_path, monkeypatch, change):
    stage = scene_index.open_stage(SAMPLES / "single_tree.usda")
    from sylva.jobs import bake as bake_mod

    scene, grid, demands = bake_mod.analyse(stage, [1.0], az_step=90, el_step=90)
    ctx = bake_plugin.BakeContext(scene=scene, grid=grid, bake_dir=tmp_path / "bake", max_resolution=16)
    every = set(demands[0].nodes)
    if change == "cells":                          # baked first for all directions but one
        demands[0].nodes = set(sorted(every)[1:])
    assert bake_plugin.run(ctx, demands[0]).baked
    assert not bake_plugin.run(ctx, demands[0]).baked                 # current
    if change == "format":
        monkeypatch.setattr(bakecache, "FORMAT_VERSION", bakecache.FORMAT_VERSION + 1)
        want = "format version differs"
    elif change == "cells":         # the camera path asks for a direction the bake lacks (one that holds
        demands[0].nodes = every    # more than is asked serves: test_auto)
        want = "inputs changed"
    elif change == "code":                                            # as after an upgrade of the kernels
        monkeypatch.setattr(bakecache, "_CODE_HASH", ["0" * 64])
        want = "inputs changed"
    else:
        value = {"step": 0.25, "light_step": 0.5, "sky_directions": 32, "sun_shadows": "exact"}[change]
        ctx = dataclasses.replace(ctx, settings={**ctx.settings, change: value})
        want = "inputs changed"
    result = bake_plugin.run(ctx, demands[0])
    assert result.baked and result.reason == want, result.reason


def test_a_moving_tree_asks_for_the_directions_of_every_frame(tmp_path):
    """A tree that turns half a turn between frames 1 and 2 (an animated
    instancer or transform): the bake asks for the directions the camera sees
    it from in its own frame at frame 2 too, found here from the stage's
    values alone (pxr), and the render of frame 2 meets no unbaked view."""
    from pxr import Sdf

    from sylva.jobs import bake
    from sylva.plugins.impostor import shot

    path = tmp_path / "turning.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(str(SAMPLES / "single_tree.usda"))
    layer.Save()
    stage = Usd.Stage.Open(str(path))
    tree = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tree"))
    op = tree.AddRotateZOp(opSuffix="turn")
    op.Set(0.0, 1.0)
    op.Set(180.0, 2.0)
    stage.GetRootLayer().Save()

    def cells(t):        # the four nodes around the camera's direction in the tree's frame at time t
        eye = np.asarray(UsdGeom.Xformable(stage.GetPrimAtPath("/Cameras/orbit"))
                         .ComputeLocalToWorldTransform(t).ExtractTranslation())
        m = np.asarray(tree.ComputeLocalToWorldTransform(t)).T
        centre = 0.5 * sum(np.asarray(b) for b in (
            UsdGeom.Boundable(stage.GetPrimAtPath("/World/Tree")).ComputeLocalBound(t, "default").GetRange()
            .GetMin(), UsdGeom.Boundable(stage.GetPrimAtPath("/World/Tree")).ComputeLocalBound(t, "default")
            .GetRange().GetMax()))
        v = (np.linalg.inv(m) @ np.append(eye, 1.0))[:3] - centre
        az = math.degrees(math.atan2(v[1], v[0])) % 360.0
        el = math.degrees(math.asin(v[2] / np.linalg.norm(v)))
        i, j = int(az // 30), int((el + 90) // 30)
        return {(i % 12, j), ((i + 1) % 12, j), (i % 12, j + 1), ((i + 1) % 12, j + 1)}

    scene, grid, demands = bake.analyse(scene_index.open_stage(path), [1.0, 2.0])
    assert cells(1.0) <= demands[0].nodes and cells(2.0) <= demands[0].nodes
    # the case is exercised: frame 1's tree alone asks for none of frame 2's directions
    still = demand.analyse(scene, scene_index.read_cameras(scene_index.open_stage(path), [1.0, 2.0]), grid)
    assert not cells(2.0) & still[0].nodes
    bake.bake(path, "1:2", bake_dir=tmp_path / "bake", resolution=(96, 96), max_resolution=32, out=lambda m: None)
    job = shot.Shot(path, tmp_path / "bake", mode="blend", resolution=(96, 96), say=lambda m: None)
    for f in (1.0, 2.0):
        aovs, _ = job.render(f)
        assert aovs["stats"]["clamped"] == 0 and aovs["alpha"].max() > 0.5, f


def test_the_code_hash_follows_the_kernels_the_volume_and_the_bake_run_and_not_the_impostors(tmp_path):
    """A copy of the package, one source edited at a time: the hash of the bake's and the
    reference's pixels changes with a kernel the volume imports only through another (grid.py,
    through volume.py) and with the bake plugin (bake hash only), not with the blend kernel."""
    import shutil

    root = SAMPLES.parent
    pkg = tmp_path / "sylva"
    shutil.copytree(root / "pipeline", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "plugins", pkg / "plugins", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "schemas", pkg / "schemas", ignore=shutil.ignore_patterns("__pycache__"))
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); import importlib.util as u; "
             "assert u.find_spec('sylva.kernels').origin.startswith(sys.argv[1]); "
             "from sylva.io import bakecache as b; print(b.pixel_sources_hash(False), b.pixel_sources_hash(True))")

    def hashes():
        out = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True, text=True, check=True)
        return tuple(out.stdout.split())

    base = hashes()
    for rel, changes in (("kernels/blend.py", (False, False)), ("kernels/grid.py", (True, True)),
                         ("plugins/bake/__init__.py", (False, True)), ("kernels/__init__.py", (True, True))):
        f = pkg / rel
        f.write_text(f.read_text() + "\n# edited\n")
        now = hashes()
        assert tuple(a != b for a, b in zip(now, base)) == changes, rel
        base = now


def test_the_bake_keeps_the_blend_levels_a_render_maps_and_they_are_the_atlas_decoded(quick_bake):
    """The bake writes the blend mode's levels beside its atlas (no render process
    decodes an atlas, and a shot's first process does not pay for it); they are
    mapped as they lie, and equal, bit for bit, the levels made by decoding the
    atlas file (the EXR's half floats, read back through OpenImageIO)."""
    from sylva.io.bakecache import sha256_file
    from sylva.method import viewblend, viewtex

    d = quick_bake / "bake" / "oak"
    atlas = d / "oak.atlas.exr"
    npy, index = viewblend.levels_paths(atlas)
    assert npy.is_file() and index.is_file()
    mapped = viewblend._mapped_levels(atlas, d / "oak.shadow.exr", d / "oak.sky.exr", npy, index, sha256_file(atlas))
    assert mapped is not None
    decoded = viewtex.load_bake(atlas, d / "oak.shadow.exr", d / "oak.sky.exr", each_tile=viewblend.tile_levels)
    assert list(mapped.cut) == list(decoded.cut) and len(decoded.cut) >= 4
    for node, chain in decoded.cut.items():
        assert len(mapped.cut[node]) == len(chain) >= 1
        for (bits, rect, r), (kept, kept_rect, kept_r) in zip(chain, mapped.cut[node]):
            assert rect == kept_rect and r == kept_r and np.array_equal(bits, kept), node
