"""Native instancing renders as the stage without it: an instanceable tree
reference, an instancer whose prototype is an instanceable reference, and
many instances of one instanceable asset sharing one prototype. Checked
against the same stage with instancing off (USD composes both to the same
world), through `sylva render` with both methods."""
import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from sylva.scene import scene_index
from conftest import SAMPLES, run_sylva
from helpers_stages import layer_over


def _pixels(path):
    return oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)


def _instanceable(stage):
    stage.GetPrimAtPath("/World/Tree").SetInstanceable(True)


def test_an_instanceable_tree_is_read_as_the_same_tree(tmp_path):
    plain = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    inst = Usd.Stage.Open(str(layer_over(SAMPLES / "single_tree.usda", tmp_path / "inst.usda", _instanceable)))
    assert inst.GetPrimAtPath("/World/Tree").IsInstance()
    a, b = scene_index.read_scene(plain, 1), scene_index.read_scene(inst, 1)
    assert len(b.instances.prototype) == len(a.instances.prototype) == 1
    np.testing.assert_array_equal(a.instances.to_world, b.instances.to_world)
    np.testing.assert_array_equal(a.prototypes[0].density, b.prototypes[0].density)
    assert b.prototypes[0].asset == a.prototypes[0].asset == "oak"


def test_instances_of_one_instanceable_asset_share_one_prototype(tmp_path):
    def edit(stage):
        _instanceable(stage)
        for k, x in enumerate((12.0, -12.0)):
            prim = stage.DefinePrim(f"/World/Tree{k}")
            prim.GetReferences().AddReference(str(SAMPLES / "assets" / "trees" / "oak" / "oak.usda"))
            prim.SetInstanceable(True)
            UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))

    stage = Usd.Stage.Open(str(layer_over(SAMPLES / "single_tree.usda", tmp_path / "three.usda", edit)))
    scene = scene_index.read_scene(stage, 1)
    assert len(scene.instances.prototype) == 3 and len(scene.prototypes) == 1
    xs = sorted(float(m[0, 3]) for m in scene.instances.to_world)
    origin = float(scene_index.read_scene(Usd.Stage.Open(str(SAMPLES / "single_tree.usda")), 1)
                   .instances.to_world[0][0, 3])
    np.testing.assert_allclose(xs, sorted([origin - 12.0, origin, origin + 12.0]), atol=1e-9)


def _instanced_prototype(stage):
    """The sample forest's instancer with every prototype an instanceable prim."""
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Forest"))
    for target in inst.GetPrototypesRel().GetTargets():
        stage.GetPrimAtPath(target).SetInstanceable(True)


def test_instancer_prototypes_that_are_instanceable_read_the_same_forest(tmp_path):
    plain = scene_index.read_scene(Usd.Stage.Open(str(SAMPLES / "forest.usda")), 1)
    stage = Usd.Stage.Open(str(layer_over(SAMPLES / "forest.usda", tmp_path / "f.usda", _instanced_prototype)))
    assert all(stage.GetPrimAtPath(t).IsInstance()
               for t in UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Forest")).GetPrototypesRel().GetTargets())
    scene = scene_index.read_scene(stage, 1)
    np.testing.assert_array_equal(scene.instances.prototype, plain.instances.prototype)
    np.testing.assert_allclose(scene.instances.to_world, plain.instances.to_world, atol=1e-12)
    assert [g.asset for g in scene.prototypes] == [g.asset for g in plain.prototypes]


@pytest.mark.parametrize("method", ["volume", "impostor"])
def test_an_instanceable_tree_renders_the_same_pixels(tmp_path, method):
    inst = layer_over(SAMPLES / "single_tree.usda", tmp_path / "inst.usda", _instanceable)
    common = ["--frames", "1", "--res", 48, 48, "--method", method, "--bake-dir", tmp_path / "bake", "-q"]
    run_sylva("render", SAMPLES / "single_tree.usda", *common, "-o", tmp_path / "a.####.exr", check=0)
    run_sylva("render", inst, *common, "-o", tmp_path / "b.####.exr", check=0)
    a, b = _pixels(tmp_path / "a.0001.exr"), _pixels(tmp_path / "b.0001.exr")
    assert a[..., 3].max() > 0.5                  # the tree is there
    np.testing.assert_array_equal(a, b)


def _instancer(stage, path, prototypes, positions, indices):
    inst = UsdGeom.PointInstancer.Define(stage, path)
    inst.CreatePositionsAttr([Gf.Vec3f(*p) for p in positions])
    inst.CreateProtoIndicesAttr(indices)
    inst.CreatePrototypesRel().SetTargets(prototypes)
    return inst


def test_nested_instancers_place_every_tree_where_both_put_it(tmp_path):
    # groves of trees: an outer instancer whose prototype holds an instancer of oaks
    oak = str(SAMPLES / "assets" / "trees" / "oak" / "oak.usda")
    outer, inner = [(0, 0, 0), (100, 0, 0)], [(0, 0, 0), (10, 0, 0), (0, 20, 0)]

    def edit(stage):
        stage.GetPrimAtPath("/World/Tree").SetActive(False)
        tree = stage.DefinePrim("/World/Groves/Protos/Grove/Trees/Protos/Oak")
        tree.GetReferences().AddReference(oak)
        tree.SetInstanceable(True)
        _instancer(stage, "/World/Groves/Protos/Grove/Trees", ["/World/Groves/Protos/Grove/Trees/Protos/Oak"],
                   inner, [0, 0, 0])
        _instancer(stage, "/World/Groves", ["/World/Groves/Protos/Grove"], outer, [0, 0])

    stage = Usd.Stage.Open(str(layer_over(SAMPLES / "single_tree.usda", tmp_path / "groves.usda", edit)))
    scene = scene_index.read_scene(stage, 1)
    assert len(scene.prototypes) == 1 and len(scene.instances.prototype) == 6
    plain = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    assert not UsdGeom.Xformable(plain.GetPrimAtPath("/World/Tree")).GetOrderedXformOps()
    lone = scene_index.read_scene(plain, 1).instances.to_world[0]        # the grid in the asset's frame
    want = sorted((o[0] + i[0] + lone[0, 3], o[1] + i[1] + lone[1, 3]) for o in outer for i in inner)
    got = sorted((float(m[0, 3]), float(m[1, 3])) for m in scene.instances.to_world)
    np.testing.assert_allclose(got, want, atol=1e-6)


def _grove(stage, positions, invisible=None):
    """The single-tree stage's oak as the prototype of an instancer at positions
    (the lone tree turned off); invisible: {time: ids} authored as invisibleIds."""
    stage.GetPrimAtPath("/World/Tree").SetActive(False)
    oak = stage.DefinePrim("/World/Grove/Protos/Oak")
    oak.GetReferences().AddReference(str(SAMPLES / "assets" / "trees" / "oak" / "oak.usda"))
    inst = _instancer(stage, "/World/Grove", ["/World/Grove/Protos/Oak"], positions, [0] * len(positions))
    for t, ids in (invisible or {}).items():
        inst.CreateInvisibleIdsAttr().Set(ids, t)


def test_invisible_ids_leave_those_instances_out(tmp_path):
    # a PointInstancer's invisibleIds (time-sampled: hidden on frame 1 only) and
    # its inactive ids hide instances; the rest keep their places and paths
    spots = [(-9.0, 0.0, 0.0), (0.0, 6.0, 0.0), (9.0, 0.0, 0.0), (0.0, -7.0, 0.0)]
    hidden = layer_over(SAMPLES / "single_tree.usda", tmp_path / "hidden.usda",
                        lambda s: _grove(s, spots, {1: [1], 2: []}))
    stage = Usd.Stage.Open(str(hidden))
    UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Grove")).DeactivateId(3)
    one, two = scene_index.read_scene(stage, 1), scene_index.read_scene(stage, 2)
    assert one.instances.paths == ("/World/Grove[0]", "/World/Grove[2]")
    assert two.instances.paths == ("/World/Grove[0]", "/World/Grove[1]", "/World/Grove[2]")
    kept = layer_over(SAMPLES / "single_tree.usda", tmp_path / "kept.usda", lambda s: _grove(s, [spots[0], spots[2]]))
    np.testing.assert_array_equal(one.instances.to_world, scene_index.read_scene(Usd.Stage.Open(str(kept)), 1)
                                  .instances.to_world)


@pytest.mark.parametrize("method", ["volume", "impostor"])
def test_invisible_ids_render_as_the_instancer_without_them(tmp_path, method):
    spots = [(-6.0, 0.0, 0.0), (0.0, 8.0, 0.0), (6.0, 0.0, 0.0)]
    hidden = layer_over(SAMPLES / "single_tree.usda", tmp_path / "hidden.usda", lambda s: _grove(s, spots, {1: [1]}))
    kept = layer_over(SAMPLES / "single_tree.usda", tmp_path / "kept.usda", lambda s: _grove(s, [spots[0], spots[2]]))
    common = ["--frames", "1", "--res", 48, 48, "--method", method, "--bake-dir", tmp_path / "bake", "-q"]
    run_sylva("render", kept, *common, "-o", tmp_path / "a.####.exr", check=0)
    run_sylva("render", hidden, *common, "-o", tmp_path / "b.####.exr", check=0)
    shown = layer_over(SAMPLES / "single_tree.usda", tmp_path / "shown.usda", lambda s: _grove(s, spots))
    run_sylva("render", shown, *common, "-o", tmp_path / "c.####.exr", check=0)
    a, b, c = (_pixels(tmp_path / f"{k}.0001.exr") for k in "abc")
    assert np.abs(c[..., :3] - a[..., :3]).max() > 0.05     # the hidden tree is in view
    np.testing.assert_array_equal(a, b)


def _second_oak(stage, path="/World/Tree2", instanceable=False, gamma=None):
    tree = stage.DefinePrim(path)
    tree.GetReferences().AddReference(str(SAMPLES / "assets" / "trees" / "oak" / "oak.usda"))
    UsdGeom.Xformable(tree).AddTranslateOp().Set(Gf.Vec3d(6.0, 4.0, 0.0))
    if instanceable:
        stage.GetPrimAtPath("/World/Tree").SetInstanceable(True)
        tree.SetInstanceable(True)
    if gamma is not None:            # an override: another tree under the same asset name
        stage.GetPrimAtPath(f"{path}/volume").CreateAttribute("sylva:gamma", Sdf.ValueTypeNames.Float).Set(gamma)


@pytest.mark.parametrize("method", ["impostor", "volume"])
def test_one_asset_referenced_twice_is_one_tree_with_or_without_instancing(tmp_path, method):
    """Two references of the oak asset, plain: one prototype of two instances
    (one read, one bake; before, two prototypes of one name shared a bake
    folder and the impostor render failed), the pixels of the same references
    made instanceable."""
    plain = layer_over(SAMPLES / "single_tree.usda", tmp_path / "plain.usda", _second_oak)
    inst = layer_over(SAMPLES / "single_tree.usda", tmp_path / "inst.usda",
                      lambda st: _second_oak(st, instanceable=True))
    scene = scene_index.read_scene(Usd.Stage.Open(str(plain)), 1)
    assert len(scene.prototypes) == 1 and list(scene.instances.prototype) == [0, 0]
    common = ["--frames", "1", "--res", 48, 48, "--method", method, "-q"]
    for name, path in (("a", plain), ("b", inst)):
        run_sylva("render", path, *common, "--bake-dir", tmp_path / name / "bake", "-o", tmp_path / f"{name}.####.exr",
                  check=0)
    a, b = _pixels(tmp_path / "a.0001.exr"), _pixels(tmp_path / "b.0001.exr")
    assert a[..., 3].max() > 0.5
    np.testing.assert_array_equal(a, b)


def test_two_different_trees_under_one_asset_name_stop_the_bake_naming_both(tmp_path):
    """The oak and an oak with another gamma, both named 'oak': their bakes
    would share a folder, so the impostor render stops first, exit 2, naming
    both prims, with nothing written."""
    path = layer_over(SAMPLES / "single_tree.usda", tmp_path / "two.usda", lambda st: _second_oak(st, gamma=8.0))
    scene = scene_index.read_scene(Usd.Stage.Open(str(path)), 1)
    assert len(scene.prototypes) == 2
    proc = run_sylva("render", path, "--res", 16, 16, "-q", "--bake-dir", tmp_path / "bake",
                     "-o", tmp_path / "out" / "f.####.exr")
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "/World/Tree/volume" in line and "/World/Tree2/volume" in line and "'oak'" in line, line
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())
    assert not list((tmp_path / "bake").rglob("*.exr")) if (tmp_path / "bake").exists() else True
