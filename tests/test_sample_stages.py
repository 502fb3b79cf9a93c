"""The committed sample stages are exactly what sample_stages/build.py makes,
and they are built like a show: component assets behind payloads, a layout
layer, a shot with camera, sun, ground and render settings."""
import filecmp
import subprocess
import sys

import numpy as np

from pxr import Kind, Usd, UsdGeom, UsdLux, UsdRender

from conftest import SAMPLES


def test_committed_files_equal_the_builder_output(tmp_path):
    subprocess.run([sys.executable, str(SAMPLES / "build.py"), str(tmp_path)], check=True)
    built = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(p.relative_to(SAMPLES) for p in SAMPLES.rglob("*")
                       if p.is_file() and p.suffix in (".usda", ".usdc", ".vti", ".vdb")
                       and "render" not in p.parts and ".bake." not in p.name
                       and "trees_detailed" not in p.parts and "detailed_forest" not in p.name)   # --detailed
    assert built == committed
    for rel in built:
        assert filecmp.cmp(tmp_path / rel, SAMPLES / rel, shallow=False), f"{rel} differs: run `make sample`"


def test_tree_assets_are_components_with_payloads():
    for folder in sorted((SAMPLES / "assets" / "trees").iterdir()):
        stage = Usd.Stage.Open(str(folder / f"{folder.name}.usda"), Usd.Stage.LoadNone)
        root = stage.GetDefaultPrim()
        assert Usd.ModelAPI(root).GetKind() == Kind.Tokens.component
        assert Usd.ModelAPI(root).GetAssetName() == folder.name
        assert root.HasAuthoredPayloads() and not root.GetChildren()   # heavy data unloaded
        stage.Load()
        vol = stage.GetPrimAtPath(f"/{folder.name}/volume")
        assert vol.GetTypeName() == "Volume" and vol.HasAPI("SylvaVolumeTreeAPI")


def test_forest_shot_matches_the_paper_forest():
    stage = Usd.Stage.Open(str(SAMPLES / "forest.usda"))
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Forest"))
    assert inst and inst.GetPrim().HasAPI("SylvaForestAPI")
    assert len(inst.GetPrototypesRel().GetTargets()) == 8
    indices = inst.GetProtoIndicesAttr().Get()
    assert len(indices) == 128 and set(indices) == set(range(8))
    assert stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == 120
    assert stage.GetTimeCodesPerSecond() == 24
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cameras/main"))
    xf = cam.GetPrim().GetAttribute("xformOp:transform")
    assert xf.GetNumTimeSamples() == 120
    elevations = []
    for f in (1, 55, 120):
        m = cam.ComputeLocalToWorldTransform(f)
        forward = -m.ExtractRotationMatrix().GetRow(2)
        elevations.append(forward[2])
    assert elevations[1] < elevations[0] - 0.3      # looks down on the forest mid-shot
    sun = [p for p in stage.Traverse() if p.IsA(UsdLux.DistantLight)]
    assert len(sun) == 1 and not sun[0].GetAttribute("xformOp:transform").ValueMightBeTimeVarying()
    settings = UsdRender.Settings(stage.GetPrimAtPath(stage.GetMetadata("renderSettingsPrimPath")))
    assert tuple(settings.GetResolutionAttr().Get()) == (1280, 720)
    product = UsdRender.Product(stage.GetPrimAtPath(settings.GetProductsRel().GetTargets()[0]))
    assert product.GetProductNameAttr().Get().endswith(".exr")
    assert [t.name for t in product.GetOrderedVarsRel().GetTargets()] == ["color", "alpha", "depth"]


def test_single_tree_orbits_at_fifteen_degrees():
    stage = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cameras/orbit"))
    for f in (1, 13, 30):
        eye = cam.ComputeLocalToWorldTransform(f).ExtractTranslation()
        horizontal = (eye[0] ** 2 + eye[1] ** 2) ** 0.5
        import math
        assert math.degrees(math.atan2(eye[2] - 5.0, horizontal)) == __import__("pytest").approx(15, abs=0.01)


def test_large_forest_is_the_shot_over_128_by_128_trees_and_any_size_can_be_made(tmp_path):
    stage = Usd.Stage.Open(str(SAMPLES / "large_forest.usda"))
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Forest"))
    assert stage.GetPrimAtPath("/World/Forest").GetPrimStack()[-1].layer.GetFileFormat().formatId == "usdc"
    indices = inst.GetProtoIndicesAttr().Get()
    positions = np.asarray(inst.GetPositionsAttr().Get())
    assert len(indices) == 128 * 128 and set(indices) == set(range(8))
    # a square of 128 columns at 12 m (jittered by at most 1.5 m), centred on the sample's
    assert np.abs(positions[:, :2]).max() <= (127 / 2) * 12.0 + 1.5 + 1e-3
    ground = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Ground"))
    assert np.abs(np.asarray(ground.GetPointsAttr().Get())).max() >= np.abs(positions).max()
    # the same camera path as the sample forest
    small = Usd.Stage.Open(str(SAMPLES / "forest.usda"))
    for f in (1, 55, 120):
        a = UsdGeom.Camera(stage.GetPrimAtPath("/Cameras/main")).ComputeLocalToWorldTransform(f)
        b = UsdGeom.Camera(small.GetPrimAtPath("/Cameras/main")).ComputeLocalToWorldTransform(f)
        assert a == b
    out = subprocess.run([sys.executable, str(SAMPLES / "build.py"), "--forest", "300", str(tmp_path)],
                         check=True, capture_output=True, text=True).stdout.strip()
    made = Usd.Stage.Open(out)
    assert len(UsdGeom.PointInstancer(made.GetPrimAtPath("/World/Forest")).GetProtoIndicesAttr().Get()) == 300


def test_the_vdb_oak_renders_as_the_vti_oak(tmp_path):
    """single_tree_vdb.usda's oak is an OpenVDB asset. Its frame, rendered through the
    CLI (references, payload, OpenVDBAsset fields), is the .vti oak's frame once the
    .vti field is read as OpenVDB reads any grid: zero beyond its last points (the
    oak's trunk and crown touch the grid's faces, where a .vti ends the field and a
    VDB's trilinear sampler falls to the background across one more voxel)."""
    from pxr import Sdf

    from conftest import run_sylva
    from sylva import registry
    from sylva.io import imageio
    from sylva.scene import fields, scene_index

    run_sylva("render", SAMPLES / "single_tree_vdb.usda", "--frames", "7", "--method", "volume", "--res", "48",
              "48", "-o", tmp_path / "vdb.####.exr", check=0)
    got = imageio.read_exr(tmp_path / "vdb.0007.exr")[0]
    vti = SAMPLES / "assets" / "trees" / "oak" / "oak.vti"
    den, col = fields.read_field(vti, "density"), fields.read_field(vti, "color")
    padded = fields.write_fields(tmp_path / "oak.npz", {"density": np.pad(den.data, 1),
                                                        "color": np.pad(col.data, ((1, 1),) * 3 + ((0, 0),))},
                                 tuple(np.asarray(den.origin) - den.spacing), den.spacing)
    stage = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    stage.SetEditTarget(stage.GetSessionLayer())
    for name in ("density", "color"):
        stage.GetPrimAtPath(f"/World/Tree/volume/{name}").GetAttribute("filePath").Set(Sdf.AssetPath(str(padded)))
    delegate = registry.load("volume", "delegate")
    want = delegate.render(scene_index.read_scene(stage, 7, resolution=(48, 48)), {})
    assert got["A"].max() > 0.5
    assert np.abs(got["A"] - want["alpha"]).max() <= 1e-6
    for i, key in enumerate("RGB"):
        assert np.abs(got[key] - want["color"][..., i]).max() <= 1e-6, key
