"""`sylva validate`: clean sample, and bad input named by prim and file, exit 2."""
import numpy as np
import pytest
from pxr import Sdf, Usd

from sylva.scene import fields
from sylva.plugins import validate as sylva_checks
from conftest import SAMPLES, run_sylva

pytestmark = pytest.mark.cli_subprocess


def test_sample_forest_is_clean():
    proc = run_sylva("validate", SAMPLES / "forest.usda", check=0)
    assert "0 error(s)" in proc.stdout
    run_sylva("validate", SAMPLES / "single_tree.usda", check=0)


def test_missing_field_file_names_prim_and_file(sample_copy):
    (sample_copy / "assets/trees/oak/oak.vti").unlink()
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    assert "/World/Forest/Prototypes/oak/volume/density.filePath" in proc.stdout
    assert "oak.vti" in proc.stdout and "Traceback" not in proc.stderr


def _poison(path, value):
    d = fields.read_field(path, "density")
    c = fields.read_field(path, "color")
    data = d.data.copy()
    data[3, 4, 5] = value
    fields.write_fields(path, {"density": data, "color": c.data}, d.origin, d.spacing)


def test_nan_density_names_prim_file_and_voxel(sample_copy):
    _poison(sample_copy / "assets/trees/pine/pine.vti", np.nan)
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    line = next(l for l in proc.stdout.splitlines() if "non-finite" in l)
    assert "/World/Forest/Prototypes/pine/volume/density" in line and "pine.vti" in line
    assert "(3, 4, 5)" in line


def test_negative_density_is_an_error(sample_copy):
    _poison(sample_copy / "assets/trees/birch/birch.vti", -1.0)
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    assert "negative value" in proc.stdout and "birch.vti" in proc.stdout


def test_bad_instancer_index_and_missing_camera_and_sun(sample_copy):
    layout = Usd.Stage.Open(str(sample_copy / "layout/forest_layout.usda"))
    attr = layout.GetPrimAtPath("/Forest").GetAttribute("protoIndices")
    idx = list(attr.Get())
    idx[5] = 11
    attr.Set(idx)
    layout.Save()
    shot = Usd.Stage.Open(str(sample_copy / "forest.usda"))
    shot.RemovePrim("/Cameras")
    shot.RemovePrim("/Lights/Sun")
    shot.Save()
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    assert "/World/Forest.protoIndices: 1 indices out of range 0..7 (first: instance 5 -> 11)" in proc.stdout
    assert "no UsdGeomCamera" in proc.stdout and "no UsdLuxDistantLight" in proc.stdout
    assert "camera /Cameras/main is not a Camera prim" in proc.stdout


def test_broken_reference_is_reported(sample_copy):
    (sample_copy / "layout/forest_layout.usda").unlink()
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    assert "forest_layout.usda" in proc.stdout


def test_missing_stage_file_exits_2_without_traceback(tmp_path):
    proc = run_sylva("validate", tmp_path / "nope.usda", check=2)
    assert "nope.usda: stage file does not exist" in proc.stderr and "Traceback" not in proc.stderr


def test_checks_run_in_process_on_an_in_memory_stage():
    stage = Usd.Stage.CreateInMemory()
    problems = sylva_checks.validate(stage)
    assert {p.message.split(":")[0] for p in problems} == {"no UsdGeomCamera on the stage",
                                                          "no UsdLuxDistantLight on the stage"}


def test_bad_light_camera_and_name_values_are_reported_by_prim(sample_copy):
    from pxr import Gf

    shot = Usd.Stage.Open(str(sample_copy / "forest.usda"))
    shot.GetPrimAtPath("/Lights/Sun").GetAttribute("inputs:intensity").Set(float("nan"))
    shot.GetPrimAtPath("/Lights/Sky").GetAttribute("inputs:color").Set(Gf.Vec3f(0.5, -0.1, 0.5))
    shot.GetPrimAtPath("/Cameras/main").GetAttribute("clippingRange").Set(Gf.Vec2f(50, 5), 30.0)  # a bad sample
    product = [p for p in shot.Traverse() if p.GetTypeName() == "RenderProduct"][0]
    product.GetAttribute("productName").Set("../../up.####.exr")
    shot.Save()
    asset = sample_copy / "assets/trees/pine/pine.usda"
    asset.write_text(asset.read_text().replace('string name = "pine"', 'string name = "../pine"'))
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    out = proc.stdout
    assert "/Lights/Sun.inputs:intensity: nan must be finite and non-negative" in out
    assert "/Lights/Sky.inputs:color" in out
    assert "/Cameras/main.clippingRange: (50, 5) must be 0 <= near < far" in out
    assert f"{product.GetPath()}.productName: '../../up.####.exr'" in out
    assert "/World/Forest/Prototypes/pine assetInfo name: '../pine'" in out
    assert "5 error(s)" in out


def test_a_dome_texture_that_is_not_there_is_refused_by_prim_and_attribute(sample_copy):
    # a texture the dome cannot read must not be lit as its constant colour
    shot = Usd.Stage.Open(str(sample_copy / "forest.usda"))
    shot.GetPrimAtPath("/Lights/Sky").CreateAttribute("inputs:texture:file", Sdf.ValueTypeNames.Asset).Set(
        Sdf.AssetPath("sky.exr"))
    shot.Save()
    proc = run_sylva("validate", sample_copy / "forest.usda", check=2)
    assert "/Lights/Sky.inputs:texture:file: 'sky.exr' not found" in proc.stdout
    proc = run_sylva("render", sample_copy / "forest.usda", "--frames", "1", "--method", "volume", check=2)
    assert "/Lights/Sky.inputs:texture:file" in proc.stderr and "Traceback" not in proc.stderr
    assert not list(sample_copy.rglob("*.exr"))       # nothing rendered
