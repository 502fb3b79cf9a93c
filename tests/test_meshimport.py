"""`sylva import-mesh`: closed parts fill, open cards cover, against closed forms."""
import numpy as np
import pytest
import pyvista as pv
from pxr import Usd, UsdGeom, Vt, Gf

from sylva.scene import meshimport, scene_index
from conftest import run_sylva


def test_a_closed_box_becomes_a_box_of_the_wood_density(tmp_path):
    # a box of 2 x 1 x 3 whose faces lie on voxel boundaries (voxels are cells of side h around points)
    h = 0.1
    lo = np.array([0.05, 0.05, 0.05])
    pv.Box(bounds=(lo[0], lo[0] + 2, lo[1], lo[1] + 1, lo[2], lo[2] + 3)).triangulate().save(tmp_path / "box.ply")
    tris = meshimport.read_mesh(tmp_path / "box.ply")
    grids, origin, spacing, stats = meshimport.voxelise(tris, h, wood_density=2.5)
    d = grids["density"]
    assert stats["closed_parts"] == 1 and stats["open_parts"] == 0
    # mass: wood density times the box's volume
    assert d.sum() * h ** 3 == pytest.approx(2.5 * 6.0, rel=1e-6)
    pts = np.stack(np.meshgrid(*[origin[a] + np.arange(d.shape[a]) * h for a in range(3)], indexing="ij"), -1)
    inside = np.all((pts > lo) & (pts < lo + (2, 1, 3)), axis=-1)
    assert np.allclose(d[inside], 2.5) and np.all(d[~inside] == 0)
    np.testing.assert_allclose(grids["color"][inside], np.tile(meshimport.BARK, (inside.sum(), 1)), atol=1e-6)
    # off the voxel faces the boundary voxels are partly inside: the mass still follows the volume
    pv.Box(bounds=(0.013, 1.27, 0.0, 0.77, 0.031, 0.9)).triangulate().save(tmp_path / "odd.ply")
    grids, _, _, _ = meshimport.voxelise(meshimport.read_mesh(tmp_path / "odd.ply"), h, wood_density=2.5)
    assert grids["density"].sum() * h ** 3 == pytest.approx(2.5 * 1.257 * 0.77 * 0.869, rel=0.01)
    d = grids["density"]
    assert ((d > 0) & (d < 2.5 - 1e-6)).sum() > 100              # partly filled voxels on every face


def test_a_single_quad_covers_its_area_in_the_voxels_it_crosses(tmp_path):
    # a tilted quad: area |(1.5, 0, 0) x (0, 0.5, 1)| = sqrt(1.5^2 + 0.75^2)
    corners = np.array([[0, 0, 0], [1.5, 0, 0], [1.5, 0.5, 1.0], [0, 0.5, 1.0]], float) + 0.013
    pv.PolyData(corners, faces=[4, 0, 1, 2, 3]).save(tmp_path / "quad.vtp")
    h = 0.05
    grids, origin, _, stats = meshimport.voxelise(meshimport.read_mesh(tmp_path / "quad.vtp"), h, leaf_density=0.8)
    area = np.hypot(1.5, 0.75)
    cover = grids["density"] / 0.8
    assert cover.sum() * h * h == pytest.approx(area, rel=1e-5)
    assert stats["card_area"] == pytest.approx(area, rel=1e-9)
    # only voxels the plane passes through: their centres within half a voxel diagonal of it
    n = np.cross(corners[1] - corners[0], corners[3] - corners[0])
    n /= np.linalg.norm(n)
    ijk = np.argwhere(cover > 0)
    dist = np.abs((origin + ijk * h - corners[0]) @ n)
    assert dist.max() <= np.sqrt(3) / 2 * h + 1e-9
    # spread evenly: a voxel fully crossed holds about cos-projected coverage, none far above 1/|n|_max
    assert cover.max() < 1.0 / np.abs(n).max() * 1.6


def test_usd_mesh_with_vertex_colours_and_a_card_becomes_a_renderable_asset(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "tree.usda"))
    trunk = UsdGeom.Mesh.Define(stage, "/Tree/Trunk")
    box = pv.Box(bounds=(-0.1, 0.1, -0.1, 0.1, 0.0, 2.0)).triangulate()
    faces = np.asarray(box.faces).reshape(-1, 4)[:, 1:]
    trunk.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in box.points]))
    trunk.CreateFaceVertexCountsAttr([3] * len(faces))
    trunk.CreateFaceVertexIndicesAttr([int(i) for i in faces.ravel()])
    trunk.CreateDisplayColorAttr([Gf.Vec3f(0.4, 0.3, 0.2)])
    card = UsdGeom.Mesh.Define(stage, "/Tree/Leaves")
    card.CreatePointsAttr([(-0.8, 0, 1.2), (0.8, 0, 1.2), (0.8, 0, 2.2), (-0.8, 0, 2.2)])
    card.CreateFaceVertexCountsAttr([4])
    card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    pv_ = card.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    pv_.Set([(0.1, 0.6, 0.1)] * 4)
    guide = UsdGeom.Mesh.Define(stage, "/Tree/Guide")              # not part of the tree
    guide.CreatePointsAttr([(5, 5, 5), (6, 5, 5), (6, 6, 5)])
    guide.CreateFaceVertexCountsAttr([3])
    guide.CreateFaceVertexIndicesAttr([0, 1, 2])
    guide.CreatePurposeAttr(UsdGeom.Tokens.guide)
    stage.GetRootLayer().Save()
    proc = run_sylva("import-mesh", tmp_path / "tree.usda", "-o", tmp_path / "assets", "--voxel", "0.05", check=0)
    assert "1 closed part(s)" in proc.stderr and "1 open part(s)" in proc.stderr
    asset = tmp_path / "assets" / "tree" / "tree.usda"
    assert asset.is_file() and str(asset) in proc.stdout
    shot = Usd.Stage.CreateInMemory()
    shot.DefinePrim("/T").GetReferences().AddReference(str(asset))
    vol = scene_index.find_volume_trees(shot.GetPseudoRoot())[0]
    g = scene_index.read_tree_grids(vol)
    # 2.2 high (in USD's float32 points), a point of margin on each side, a voxel of 0.05
    assert g.density.shape[2] == int(np.ceil(float(np.float32(2.2)) / 0.05 - 1e-9)) + 3
    assert g.spacing == (0.05, 0.05, 0.05)
    lo, hi = g.local_box
    assert hi[2] - lo[2] < 2.4 and lo[0] > -1.0                    # the guide far away was left out
    leaf = g.density > 0
    green = g.color[leaf][:, 1] > 0.5
    # the card's voxels carry its green, the trunk's its brown
    assert green.sum() > 50 and (~green).sum() > 50
    np.testing.assert_allclose(g.color[leaf][green].mean(0), [0.1, 0.6, 0.1], atol=0.02)


@pytest.mark.parametrize("argv,needle", [
    (["nope.obj"], "nope.obj: mesh file does not exist"),
    (["mesh.txt"], "unknown mesh format"),
    (["box.ply", "--voxel", "0"], "--voxel 0"),
    (["box.ply", "--voxel", "0.0001"], "at most 256 points"),
    (["box.ply", "--name", "../x"], "--name: '../x' cannot name a file"),
])
def test_bad_import_input_is_one_line(tmp_path, argv, needle):
    pv.Box().triangulate().save(tmp_path / "box.ply")
    (tmp_path / "mesh.txt").write_text("x")
    proc = run_sylva("import-mesh", *argv, "-o", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out").exists()
