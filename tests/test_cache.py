"""A render session's cache (sylva/cache.py): typed entries, each kind keeping
its last keys, under one memory budget that `sylva render --cache-mb` sets;
what the budget drops is made again, the same pixels."""
import json

import numpy as np
import pytest

from conftest import SAMPLES, run_sylva
from sylva.cache import Cache, budget_of, nbytes
from sylva.errors import InputError
from sylva.io import imageio

MB = 1024 * 1024


def test_a_kind_keeps_its_last_keys_and_children_count_against_the_one_budget():
    c = Cache(budget=10 * MB)
    a, b, d = (np.zeros(MB // 8) for _ in range(3))        # 1 MB each
    c.put("map", a, "a", keep=2)
    c.put("map", b, "b", keep=2)
    c.put("map", d, "d", keep=2)                           # pushes "a", the oldest, out
    assert c.get("map", "a") is None and c.get("map", "b") is b and c.get("map", "d") is d
    assert c.values("map") == [b, d]
    light = c.child("sun 2")
    light.put("light", np.zeros(MB // 4))                  # 2 MB
    assert c.measure() == 4 * MB
    c.drop("map")
    assert c.values("map") == [] and c.measure() == 2 * MB


def test_a_buffer_shared_by_entries_counts_once_and_views_count_their_base():
    big = np.ones((256, 1024), np.float32)                 # 1 MB
    assert nbytes({"x": big, "y": big[10:20], "z": (big.T, 3)}) == MB
    c = Cache(budget=10 * MB)
    c.put("forest", (object(), big))
    c.child("sun 2").put("forest", (object(), big))        # the packed volumes, shared
    assert c.measure() == MB


def test_fit_drops_the_least_recently_used_first_and_what_the_frame_used_last_with_a_note():
    c = Cache(budget=int(2.5 * MB))
    for key in "abc":
        c.put("tile", np.zeros(MB // 8), key, keep=9)
    c.fit()                                                # frame 1 used all three: one must go
    assert c.values("tile") and len(c.values("tile")) == 2 and c.get("tile", "a") is None
    assert len(c.notes) == 1 and "the tile (1 MB)" in c.notes[0] and "--cache-mb" in c.notes[0]
    c.get("tile", "b")                                     # frame 2 uses b, adds d
    c.put("tile", np.zeros(MB // 8), "d", keep=9)
    assert c.fit() == 2 * MB
    assert c.get("tile", "c") is None and c.get("tile", "b") is not None   # c, unused since frame 1, went
    assert len(c.notes) == 1                               # said once


@pytest.mark.parametrize("given,where", [("-1", "--cache-mb"), ("0", "--cache-mb"), ("inf", "--cache-mb"),
                                         ("lots", "--cache-mb")])
def test_a_budget_that_is_not_a_positive_number_is_refused(given, where):
    with pytest.raises(InputError, match=where):
        budget_of(given)


def test_the_budget_comes_from_the_option_then_the_environment(monkeypatch):
    monkeypatch.setenv("SYLVA_CACHE_MB", "12")
    assert budget_of(None) == 12 * MB
    assert budget_of(3) == 3 * MB
    monkeypatch.setenv("SYLVA_CACHE_MB", "many")
    with pytest.raises(InputError, match="SYLVA_CACHE_MB"):
        budget_of(None)
    monkeypatch.delenv("SYLVA_CACHE_MB")
    assert budget_of(None) > 0


def _header(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    try:
        return json.loads(inp.spec().getattribute("sylva:cache"))
    finally:
        inp.close()


@pytest.mark.parametrize("method", ["volume", "impostor"])
def test_a_shot_under_a_tiny_budget_makes_its_light_again_each_frame_with_the_same_pixels(tmp_path, method):
    stage = SAMPLES / "single_tree.usda"
    common = ["render", stage, "--frames", "1:3", "--res", 48, 48, "--method", method, "-q",
              "--bake-dir", tmp_path / "bake"]
    wide = run_sylva(*common, "-o", tmp_path / "a" / "f.####.exr", check=0)
    tiny = run_sylva(*common, "-o", tmp_path / "b" / "f.####.exr", "--cache-mb", "0.001", check=0)
    assert "note: cache:" not in wide.stderr
    notes = [line for line in tiny.stderr.splitlines() if "note: cache:" in line]
    assert notes and len(notes) == len(set(notes)), tiny.stderr       # each said once for the shot
    for f in (1, 2, 3):
        a = imageio.read_exr(tmp_path / "a" / f"f.{f:04d}.exr")[0]
        b = imageio.read_exr(tmp_path / "b" / f"f.{f:04d}.exr")[0]
        for ch in "RGBA":
            np.testing.assert_array_equal(a[ch], b[ch])
        kept_wide, kept_tiny = _header(tmp_path / "a" / f"f.{f:04d}.exr"), _header(tmp_path / "b" / f"f.{f:04d}.exr")
        assert kept_wide["keptBytes"] > 1024 and kept_tiny["budgetBytes"] == 1048
        if method == "volume":
            assert kept_tiny["keptBytes"] <= 1048
        else:       # the blend tiles stay (the bakes' own, taken over), the rest goes
            assert 0 < kept_tiny["keptBytes"] < kept_wide["keptBytes"]
    bad = run_sylva(*common, "-o", tmp_path / "c" / "f.####.exr", "--cache-mb", "-3", check=2)
    assert bad.stderr.strip().count("\n") == 0 and "--cache-mb" in bad.stderr
    assert not (tmp_path / "c").exists()
