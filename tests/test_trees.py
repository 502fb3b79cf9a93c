"""The procedural tree generator: deterministic, varied, any size."""
import numpy as np
import pytest

from sylva.scene import trees
from conftest import run_sylva


def test_same_seed_same_tree_other_seed_other_tree():
    a = trees.generate(trees.spec_for("oak", seed=3))
    b = trees.generate(trees.spec_for("oak", seed=3))
    c = trees.generate(trees.spec_for("oak", seed=4))
    np.testing.assert_array_equal(a["density"], b["density"])
    assert np.abs(a["density"] - c["density"]).mean() > 0.01


def test_the_eight_sample_species_differ_visibly():
    silhouettes = {}
    for name in trees.SAMPLE_NAMES:
        g = trees.generate(trees.spec_for(name))
        d, c = g["density"], g["color"]
        assert d.shape == (64, 64, 64) and c.shape == (64, 64, 64, 3)
        assert d.dtype == np.float32 and np.isfinite(d).all() and d.min() >= 0
        assert 0 <= c.min() and c.max() <= 1
        silhouettes[name] = 1 - np.exp(-0.5 * d.sum(axis=1))   # side view opacity
    names = list(silhouettes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            diff = np.abs(silhouettes[a] - silhouettes[b]).mean()
            assert diff > 0.03, f"{a} and {b} look alike (mean silhouette difference {diff:.3f})"


def test_trunk_stands_on_the_ground_and_leaves_are_green_or_autumnal():
    spec = trees.spec_for("oak")
    g = trees.generate(spec)
    d, c = g["density"], g["color"]
    centre = d.shape[0] // 2
    assert d[centre - 1:centre + 2, centre - 1:centre + 2, 0].max() > 1.0   # wood at the base
    crown = d[..., 40:] > 0.2
    leaves = c[..., 40:, :][crown]
    assert len(leaves) > 1000 and leaves[:, 1].mean() > leaves[:, 2].mean()   # green over blue


@pytest.mark.parametrize("dims", [(16, 16, 16), (40, 24, 32)])
def test_any_size_including_non_cubic(dims):
    spec = trees.TreeSpec("pine", 1, dims, 10.0)
    g = trees.generate(spec)
    assert g["density"].shape == dims and g["density"].max() > 0


def test_trees_command_writes_loadable_files(tmp_path):
    run_sylva("trees", tmp_path, "--species", "birch", "pine", "--size", "24", "--seed", "5", check=0)
    from sylva.scene import fields

    f = fields.read_field(tmp_path / "birch.vti", "density")
    assert f.dims == (24, 24, 24) and f.data.max() > 0
    run_sylva("trees", tmp_path / "npz", "--species", "oak", "--size", "16", "--format", "npz", check=0)
    assert fields.read_field(tmp_path / "npz" / "oak.npz", "color").data.shape == (16, 16, 16, 3)
    bad = run_sylva("trees", tmp_path, "--size", "3")
    assert bad.returncode == 2 and "--size 3" in bad.stderr and "Traceback" not in bad.stderr
