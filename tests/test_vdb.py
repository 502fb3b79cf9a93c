"""OpenVDB fields: files written by two libraries, read into Sylva, rendered
against the same field from .npz (a separate reader) and the same placement
by USD's own transform stack."""
import math
import struct

import numpy as np
import pytest
from pxr import Gf, Usd, UsdVol

from conftest import run_sylva
from helpers_stages import stage_with_volumes
from sylva import registry
from sylva.io import vdb
from sylva.scene import fields, scene_index
from sylva.errors import InputError

SPACING = 0.25


def _blob(shape=(18, 16, 14), seed=3):
    """A lumpy density with empty margins and a hole, and a colour that varies."""
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij"), -1)
    r = np.linalg.norm(idx * [1.0, 1.2, 1.4], axis=-1)
    d = np.clip((0.8 - r) * 4, 0, 1) * (0.5 + rng.random(shape))
    d[tuple(n // 2 for n in shape)] = 0.0
    c = np.stack([0.2 + 0.6 * (idx[..., 0] + 1) / 2, 0.5 + 0.0 * r, 0.8 - 0.5 * (idx[..., 2] + 1) / 2], -1)
    return d.astype(np.float32), c.astype(np.float32)


def _render(stage):
    scene = scene_index.read_scene(stage, 1)
    delegate = registry.load("volume", "delegate")
    return delegate.render(scene, {"subsamples": 1})


def _stage(tmp, path, dims, xf=None, sky=(0.0, 0.0, 0.0)):
    return stage_with_volumes(tmp, [(path, dims, xf)], eye=(9.0, -7.0, 5.0), target=(1.8, 1.6, 1.4),
                              sun=(0.3, -0.5, 0.8), sky=sky, res=(40, 40), focal=35.0, aperture=2.4, gamma=2.0)


def _rotated_vdb(path, d, c, rot, offset, size):
    """A VDB whose AffineMap is `rot` scaled by `size` and offset: written by
    xuvdb, whose matrix is the transpose of OpenVDB's, then stored as OpenVDB
    lays it out (row vectors, world = [i j k 1] * M, translation in row 4)."""
    from sylva.io.vdb import _libraries

    xuvdb = _libraries()
    grids = []
    for name, arr in (("density", d), ("Cd", c)):
        g = xuvdb.VdbGrid.from_dense(arr, voxel_size=(size,) * 3, origin_world=tuple(offset), name=name,
                                     background=(0.0, 0.0, 0.0) if arr.ndim == 4 else 0.0, leaf_log2=3,
                                     active=d > 0)
        g.rotation = np.asarray(rot, np.float64)
        g.is_axis_aligned = False
        grids.append(g)
    xuvdb.write_vdb(str(path), grids)
    data = bytearray(path.read_bytes())
    m = np.eye(4)
    m[:3, :3] = (np.asarray(rot) * size).T
    m[3, :3] = offset
    at, n = 0, 0
    while (at := data.find(b"AffineMap", at)) >= 0:
        at += len(b"AffineMap")
        data[at:at + 128] = m.astype("<f8").tobytes()
        n += 1
    assert n == 2
    path.write_bytes(bytes(data))


def test_vdb_renders_as_the_same_field_from_npz(tmp_path):
    d, c = _blob()
    origin = (0.5, -0.25, 0.75)
    npz = fields.write_fields(tmp_path / "t.npz", {"density": d, "color": c}, origin, (SPACING,) * 3)
    vdbf = fields.write_fields(tmp_path / "t.vdb", {"density": d, "color": c}, origin, (SPACING,) * 3)
    # dense over the active box grown by a voxel each way, not the whole array
    nz = np.argwhere(d > 0)
    field = fields.read_field(vdbf, "density")
    assert field.data.shape == tuple(nz.max(0) - nz.min(0) + 3)
    assert np.allclose(field.origin, np.asarray(origin) + (nz.min(0) - 1) * SPACING)
    a = _render(_stage(tmp_path, npz, d.shape))
    b = _render(_stage(tmp_path, vdbf, d.shape))
    assert a["alpha"].max() > 0.5
    for key in ("color", "alpha"):
        assert np.abs(a[key] - b[key]).max() <= 1e-6


def test_blosc_and_zip_compressed_grids_read_the_same(tmp_path):
    from sylva.io.vdb import _libraries

    xuvdb = _libraries()
    d, _ = _blob((12, 11, 10))
    d = np.round(d * 4) / 4            # few distinct values: Blosc's byte shuffle shrinks them
    plain = fields.write_fields(tmp_path / "p.vdb", {"density": d}, (0, 0, 0), (SPACING,) * 3)
    g = xuvdb.VdbGrid.from_dense(d, voxel_size=(SPACING,) * 3, name="density", leaf_log2=3)
    xuvdb.write_vdb(str(tmp_path / "b.vdb"), [g], blosc=True)
    assert (tmp_path / "b.vdb").stat().st_size < plain.stat().st_size
    a, b = fields.read_field(plain, "density"), fields.read_field(tmp_path / "b.vdb", "density")
    assert a.index_lo == b.index_lo and np.array_equal(a.data, b.data)


def test_a_vdb_written_by_tinyvdb_reads_back(tmp_path):
    """tinyvdb (C++) rebuilds a grid from sparse voxels in a template file and saves it:
    Sylva's reader finds exactly those values at those indices, zero elsewhere."""
    import tinyvdb

    t = np.zeros((4, 4, 4), np.float32)
    t[1, 1, 1] = 1.0
    fields.write_fields(tmp_path / "template.vdb", {"density": t}, (2.0, 0.0, -1.0), (0.5,) * 3)
    f = tinyvdb.open(str(tmp_path / "template.vdb"))
    f.read_grids()
    coords = np.array([[3, 4, 5], [9, 4, 7], [3, 12, 5], [-2, 4, 5]], np.int32)
    values = np.array([0.25, 1.5, 3.0, 0.75], np.float32)
    f.replace_grid_from_sparse(0, coords.tobytes(), values.tobytes(), "density")
    f.save(str(tmp_path / "tiny.vdb"))
    field = fields.read_field(tmp_path / "tiny.vdb", "density")
    lo = np.asarray(field.index_lo)
    assert tuple(lo) == (-3, 3, 4)
    assert np.allclose(field.origin, np.array([2.0, 0.0, -1.0]) + lo * 0.5)
    got = [float(field.data[tuple(ci - lo)]) for ci in coords]
    assert got == values.tolist()
    assert math.isclose(float(field.data.sum()), float(values.sum()), rel_tol=1e-6)


def test_sylvas_vdb_is_read_by_tinyvdb(tmp_path):
    """The file Sylva writes, read by the other library: the same active voxels and values,
    the same voxel size and translation."""
    import tinyvdb

    d, _ = _blob((10, 9, 8))
    fields.write_fields(tmp_path / "s.vdb", {"density": d}, (1.0, 2.0, 3.0), (0.2, 0.3, 0.4))
    f = tinyvdb.open(str(tmp_path / "s.vdb"))
    f.read_grids()
    g = f.grid(0)
    assert np.allclose(g.transform["voxel_size"], (0.2, 0.3, 0.4))
    assert np.allclose(g.transform["translation"], (1.0, 2.0, 3.0))
    sp = g.to_sparse()
    coords = np.frombuffer(sp["coords"], np.int32).reshape(-1, 3)
    vals = np.frombuffer(sp["values"], np.float32)
    assert sp["count"] == int((d > 0).sum())
    assert np.array_equal(vals, d[tuple(coords.T)])


def test_rotated_offset_grid_renders_where_usd_would_put_it(tmp_path):
    d, c = _blob((12, 10, 16))
    angle = math.radians(35.0)
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    offset = np.array([1.5, 0.5, 0.25])
    path = tmp_path / "rot.vdb"
    _rotated_vdb(path, d, c, rot, offset, SPACING)
    field = fields.read_field(path, "density")
    assert np.allclose(field.frame[:3, :3], rot) and np.allclose(field.frame[:3, 3], offset)
    npz = fields.write_fields(tmp_path / "t.npz", {"density": d, "color": c}, (0, 0, 0), (SPACING,) * 3)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, offset
    xf = Gf.Matrix4d(*m.T.ravel().tolist())          # Gf: row vectors, translation in the last row
    a = _render(_stage(tmp_path, npz, d.shape, xf))
    b = _render(_stage(tmp_path, path, d.shape))
    plain = _render(_stage(tmp_path, npz, d.shape))
    assert a["alpha"].sum() > 20
    assert np.abs(a["alpha"] - plain["alpha"]).max() > 0.5      # the rotation moves the tree
    for key in ("color", "alpha"):
        assert np.abs(a[key] - b[key]).max() <= 2e-5


def test_houdini_style_fields_density_and_cd(tmp_path):
    """field:density and field:Cd (no field:color), grids of different active boxes on one
    index map: the colour is read over the density's box."""
    d, c = _blob((10, 10, 10))
    c_only = np.zeros_like(c)
    c_only[2:9, 1:8, 3:10] = c[2:9, 1:8, 3:10]
    vdb.write_grids(tmp_path / "h.vdb", {"density": d}, (0, 0, 0), (SPACING,) * 3)
    vdb.write_grids(tmp_path / "hc.vdb", {"Cd": c_only}, (0, 0, 0), (SPACING,) * 3)
    stage = Usd.Stage.CreateInMemory()
    vol = UsdVol.Volume.Define(stage, "/V")
    vol.GetPrim().ApplyAPI("SylvaVolumeTreeAPI")
    for name, file in (("density", "h.vdb"), ("Cd", "hc.vdb")):
        a = UsdVol.OpenVDBAsset.Define(stage, f"/V/{name}")
        a.CreateFilePathAttr(str(tmp_path / file))
        a.CreateFieldNameAttr(name)
        vol.CreateFieldRelationship(name, a.GetPath())
    grids = scene_index.read_tree_grids(vol.GetPrim())
    nz = np.argwhere(d > 0)
    lo, hi = nz.min(0) - 1, nz.max(0) + 2
    want = np.zeros(tuple(hi - lo) + (3,), np.float32)
    sel = tuple(slice(max(0, a), b) for a, b in zip(lo, hi))
    want[tuple(slice(s.start - l, s.stop - l) for s, l in zip(sel, lo))] = c_only[sel]
    assert grids.density.shape == want.shape[:3]
    assert np.array_equal(grids.color, want)


def _bad_stage(tmp_path, file, **attrs):
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    vol = UsdVol.Volume.Define(stage, "/Tree")
    vol.GetPrim().ApplyAPI("SylvaVolumeTreeAPI")
    a = UsdVol.OpenVDBAsset.Define(stage, "/Tree/density")
    a.CreateFilePathAttr(str(file))
    a.CreateFieldNameAttr(attrs.get("name", "density"))
    if "index" in attrs:
        a.CreateFieldIndexAttr(attrs["index"])
    vol.CreateFieldRelationship("density", a.GetPath())
    stage.Save()
    return tmp_path / "bad.usda"


@pytest.mark.parametrize("case, expect", [
    ("missing file", "field file"),
    ("missing grid", "no grid named 'dens'"),
    ("vec3 density", "expected 1-component values"),
    ("nan", "non-finite value"),
    ("negative", "negative value"),
    ("background", "density background 0.5"),
    ("index", "fieldIndex 1"),
    ("not vdb", "not an OpenVDB file"),
])
def test_bad_vdb_fields_are_named(tmp_path, case, expect):
    d = np.zeros((6, 6, 6), np.float32)
    d[2:4, 2:4, 2:4] = 1.0
    file, attrs = tmp_path / "f.vdb", {}
    if case == "missing file":
        file = tmp_path / "nowhere.vdb"
    elif case == "missing grid":
        attrs["name"] = "dens"
    elif case == "vec3 density":
        vdb.write_grids(file, {"density": np.stack([d] * 3, -1)}, (0, 0, 0), (1.0,) * 3)
    elif case in ("nan", "negative"):
        d[3, 3, 3] = np.nan if case == "nan" else -1.0
    elif case == "background":
        from sylva.io.vdb import _libraries

        xuvdb = _libraries()
        xuvdb.write_vdb(str(file), [xuvdb.VdbGrid.from_dense(d + 0.5, background=0.5, name="density",
                                                               active=d > 0, leaf_log2=3)])
    elif case == "index":
        attrs["index"] = 1
    elif case == "not vdb":
        file.write_bytes(b"this is no volume file at all")
    if case not in ("missing file", "vec3 density", "background", "not vdb"):
        vdb.write_grids(file, {"density": d}, (0, 0, 0), (1.0,) * 3, active=d != 0)
    stage = _bad_stage(tmp_path, file, **attrs)
    proc = run_sylva("validate", stage)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    out = (proc.stdout + proc.stderr).strip()
    assert expect in out and "/Tree" in out, out
    assert "Traceback" not in out


def test_trees_format_vdb_asset_holds_the_vti_assets_field(tmp_path):
    for fmt in ("vdb", "vti"):
        run_sylva("trees", tmp_path / fmt, "--species", "birch", "--size", "24", "--asset", "--format", fmt,
                  check=0)
    payload = Usd.Stage.Open(str(tmp_path / "vdb" / "birch" / "birch.payload.usda"))
    assert payload.GetPrimAtPath("/birch/volume/Cd").GetTypeName() == "OpenVDBAsset"
    out = []
    for fmt in ("vdb", "vti"):
        stage = Usd.Stage.Open(str(tmp_path / fmt / "birch" / "birch.usda"))
        grids = scene_index.read_tree_grids(stage.GetPrimAtPath("/birch/volume"))
        lo, hi = grids.local_box
        out.append((grids, lo))
    (g_vdb, lo_vdb), (g_vti, lo_vti) = out
    # the VDB holds the active box grown by a voxel (which may pass the .vti's edge), the
    # .vti the whole grid: compare on the VDB's box, the .vti padded with empty space
    off = np.rint((lo_vdb - lo_vti) / np.asarray(g_vti.spacing)).astype(int) + 1
    sel = tuple(slice(o, o + n) for o, n in zip(off, g_vdb.density.shape))
    dens = np.pad(g_vti.density, 1)
    col = np.pad(g_vti.color, ((1, 1), (1, 1), (1, 1), (0, 0)))
    assert np.array_equal(g_vdb.density, dens[sel])
    assert np.abs(g_vdb.color - col[sel])[g_vdb.density > 0].max() <= 1e-7
    assert g_vti.density.sum() == pytest.approx(g_vdb.density.sum(), rel=1e-6)


def test_vdb_write_is_atomic_and_reports_bad_input(tmp_path):
    with pytest.raises(ValueError):
        vdb.write_grids(tmp_path / "x.vdb", {"density": np.zeros((4, 4, 4)), "Cd": np.zeros((5, 4, 4, 3))},
                        (0, 0, 0), (1.0,) * 3)
    assert not list(tmp_path.iterdir())
    with pytest.raises(InputError, match="no active voxels"):
        vdb.write_grids(tmp_path / "e.vdb", {"density": np.zeros((4, 4, 4), np.float32)}, (0, 0, 0), (1.0,) * 3)
        fields.read_field(tmp_path / "e.vdb", "density")
    assert struct.unpack("<q", (tmp_path / "e.vdb").read_bytes()[:8])[0] == vdb.MAGIC
