"""Where the method is weak: each case renders with both methods through
`sylva render` and either stays within a stated error of the reference or
takes a stated fallback. Bounds are about twice what was measured."""
import math

import numpy as np

from sylva.io import imageio
from sylva.scene import fields, trees
from sylva.tools import metrics
from helpers_stages import stage_with_volumes
from conftest import run_sylva


def _stage(tmp_path, name, density, eye, target, sun=(-0.5, -0.4, 0.75), spacing=0.25, res=(64, 48),
           focal=35.0, color=(0.3, 0.5, 0.2)):
    path = fields.write_fields(tmp_path / f"{name}.npz", {
        "density": density.astype(np.float32),
        "color": np.broadcast_to(np.asarray(color, np.float32), density.shape + (3,)).copy()},
        (0, 0, 0), (spacing,) * 3)
    stage = stage_with_volumes(tmp_path, [(path, density.shape, None)], eye=eye, target=target, sun=sun,
                               sky=(0.5, 0.6, 0.8), ground=True, res=res, aperture=24.0, focal=focal)
    out = tmp_path / f"{name}.usda"
    stage.GetRootLayer().Export(str(out))
    return out


def _both(tmp_path, stage, name):
    """The impostor and the reference with the bake's own dome (the per-voxel
    grid): what is left is the method's failure, not the grid's dome bias."""
    got, procs = {}, {}
    for method in ("impostor", "volume"):
        grid = ("-s", "sky_shadows=grid") if method == "volume" else ()
        proc = run_sylva("render", stage, "--method", method, "--frames", "0", "-q", *grid,
                         "-o", tmp_path / name / method / "f.####.exr")
        assert proc.returncode == 0, proc.stderr
        procs[method] = proc
        chans = imageio.read_exr(tmp_path / name / method / "f.0000.exr")[0]
        got[method] = np.stack([chans[c] for c in "RGB"], -1)
        assert np.isfinite(got[method]).all() and got[method].min() >= 0
    return got["impostor"], got["volume"], procs["impostor"]


def _tree(dims=(24, 24, 24), species="oak"):
    return trees.generate(trees.TreeSpec(species, 3, dims, 6.0))["density"]


def test_empty_volume_renders_the_ground_alone(tmp_path):
    stage = _stage(tmp_path, "empty", np.zeros((12, 12, 12)), eye=(10, -10, 6), target=(1.5, 1.5, 1))
    imp, ref, _ = _both(tmp_path, stage, "empty")
    np.testing.assert_allclose(imp, ref, atol=1e-5)


def test_fully_opaque_volume(tmp_path):
    stage = _stage(tmp_path, "opaque", np.full((12, 12, 12), 200.0), eye=(10, -10, 6), target=(1.5, 1.5, 1.5))
    imp, ref, _ = _both(tmp_path, stage, "opaque")
    m = metrics.compare(imp, ref)
    print(stage.stem, m)
    assert m["flip"] < 0.08, m          # measured 0.036 (blend; paper mode 0.041)


def test_grazing_sun(tmp_path):
    sun = (math.cos(math.radians(3)), 0.0, math.sin(math.radians(3)))
    stage = _stage(tmp_path, "grazing", _tree(), eye=(12, -16, 6), target=(3, 3, 2.5), sun=sun)
    imp, ref, _ = _both(tmp_path, stage, "grazing")
    m = metrics.compare(imp, ref)
    print(stage.stem, m)
    assert m["flip"] < 0.06, m          # measured 0.020 (blend; paper mode 0.030)


def test_top_down_view_is_the_pole(tmp_path):
    stage = _stage(tmp_path, "top", _tree(), eye=(2.9, 2.9, 40), target=(2.9, 2.9, 0))
    imp, ref, _ = _both(tmp_path, stage, "top")
    m = metrics.compare(imp, ref)
    print(stage.stem, m)
    assert m["flip"] < 0.015, m         # measured 0.0056 (blend; paper mode 0.0072)


def test_sub_pixel_tree_far_away(tmp_path):
    stage = _stage(tmp_path, "far", _tree(), eye=(2.9, -900, 60), target=(2.9, 2.9, 2.5), focal=50.0)
    imp, ref, _ = _both(tmp_path, stage, "far")
    assert metrics.compare(imp, ref)["mean_abs"] < 2e-3   # measured 0 (the tree is under a pixel)


def test_non_cubic_volume(tmp_path):
    stage = _stage(tmp_path, "flat", _tree((40, 24, 32), "acacia"), eye=(18, -14, 7), target=(5, 3, 3))
    imp, ref, _ = _both(tmp_path, stage, "flat")
    m = metrics.compare(imp, ref)
    print(stage.stem, m)
    assert m["flip"] < 0.05, m          # measured 0.017 (blend; paper mode 0.025)


def test_camera_inside_the_tree_is_volume_rendered_or_dropped_with_a_note(tmp_path):
    stage = _stage(tmp_path, "inside", _tree(), eye=(2.9, 2.9, 3.0), target=(6, 6, 3.0))
    imp, ref, proc = _both(tmp_path, stage, "inside")
    # the default fallback: the tree around the eye is volume-rendered (preview settings) among the
    # texels, so the frame is the reference's within the preview's own error, and nothing is dropped
    assert "not drawn" not in proc.stderr, proc.stderr
    m = metrics.compare(imp, ref)
    print("inside, near volume", m)
    assert m["flip"] < 0.02, m          # measured 0.0081
    # near=drop: the stated older fallback, the tree left out with a note
    out = tmp_path / "inside" / "drop" / "f.####.exr"
    proc = run_sylva("render", stage, "--frames", "0", "-q", "-s", "near=drop", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "1 tree(s) with the camera inside not drawn" in proc.stderr
    chans = imageio.read_exr(tmp_path / "inside" / "drop" / "f.0000.exr")[0]
    dropped = np.stack([chans[c] for c in "RGB"], -1)
    assert metrics.compare(dropped, ref)["flip"] > 2 * m["flip"] + 0.02


def test_a_stage_without_trees_renders_with_both_methods(tmp_path):
    from pxr import Usd, UsdGeom
    from sylva.scene import authoring

    stage = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    authoring.define_environment(stage)
    authoring.define_camera(stage, "/Cam", {Usd.TimeCode.Default(): authoring.look_at((0, -20, 5), (0, 0, 0))})
    authoring.define_render_settings(stage, "/Cam", (32, 18), str(tmp_path / "out" / "f.####.exr"))
    stage.Save()
    imp, ref, _ = _both(tmp_path, tmp_path / "bare.usda", "bare")
    np.testing.assert_allclose(imp, ref, atol=1e-6)
