"""Field files: .vti and .npz round trips, and errors that name the file."""
import numpy as np
import pytest

from sylva.scene import fields
from sylva.errors import InputError


def _grids(shape=(5, 6, 7)):
    rng = np.random.default_rng(1)
    return {"density": rng.random(shape, dtype=np.float32),
            "color": rng.random(shape + (3,), dtype=np.float32)}


@pytest.mark.parametrize("ext", ["vti", "npz"])
def test_round_trip_keeps_values_axes_and_placement(tmp_path, ext):
    grids = _grids()
    path = fields.write_fields(tmp_path / f"t.{ext}", grids, (1.0, -2.0, 0.5), (0.1, 0.2, 0.3))
    for name, arr in grids.items():
        f = fields.read_field(path, name)
        assert f.data.shape == arr.shape
        np.testing.assert_array_equal(f.data, arr)
        assert f.origin == pytest.approx((1.0, -2.0, 0.5)) and f.spacing == pytest.approx((0.1, 0.2, 0.3))
    lo, hi = fields.read_field(path, "density").bounds
    np.testing.assert_allclose(hi, [1.0 + 0.4, -2.0 + 1.0, 0.5 + 1.8])


def test_write_leaves_no_temporary_and_replaces_atomically(tmp_path):
    fields.write_fields(tmp_path / "t.vti", _grids(), (0, 0, 0), (1, 1, 1))
    fields.write_fields(tmp_path / "t.vti", _grids(), (0, 0, 0), (1, 1, 1))
    assert [p.name for p in tmp_path.iterdir()] == ["t.vti"]


def test_failed_write_leaves_nothing(tmp_path):
    bad = {"density": np.zeros((4, 4, 4), np.float32), "color": np.zeros((3, 3, 3, 3), np.float32)}
    with pytest.raises(ValueError):
        fields.write_fields(tmp_path / "t.vti", bad, (0, 0, 0), (1, 1, 1))
    assert list(tmp_path.iterdir()) == []


def test_missing_truncated_and_unknown_files_name_the_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        fields.read_field(tmp_path / "none.vti", "density")
    path = fields.write_fields(tmp_path / "t.vti", _grids(), (0, 0, 0), (1, 1, 1))
    data = path.read_bytes()
    (tmp_path / "cut.vti").write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match="cut.vti"):
        fields.read_field(tmp_path / "cut.vti", "density")
    with pytest.raises(InputError, match="no point-data array 'leaves'"):
        fields.read_field(path, "leaves")
    with pytest.raises(InputError, match="extension"):
        fields.read_field(tmp_path / "t.raw", "density")


def test_check_values_rejects_nan_negative_and_flat_grids():
    good = fields.Field(np.ones((3, 3, 3), np.float32), (0, 0, 0), (1, 1, 1))
    fields.check_values(good, "here", components=1)
    nan = good.data.copy()
    nan[1, 2, 0] = np.nan
    with pytest.raises(InputError, match=r"here: non-finite value .* \(1, 2, 0\)"):
        fields.check_values(fields.Field(nan, (0, 0, 0), (1, 1, 1)), "here", components=1)
    with pytest.raises(InputError, match="negative"):
        fields.check_values(fields.Field(-good.data, (0, 0, 0), (1, 1, 1)), "here", components=1)
    with pytest.raises(InputError, match="at least 2"):
        fields.check_values(fields.Field(np.ones((1, 3, 3), np.float32), (0, 0, 0), (1, 1, 1)), "x", components=1)
    with pytest.raises(InputError, match="3-component"):
        fields.check_values(good, "x", components=3)
