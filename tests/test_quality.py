"""The volume method's cheap settings: rendering at a fraction of the
resolution (resolution_scale), the dome's random turning seeded (sky_seed:
the reference's noise floor) and the --quality presets, checked against
closed forms, OpenImageIO's resampler and the same settings spelt out."""
import json

import numpy as np
import OpenImageIO as oiio
import pytest

from sylva.errors import InputError
from sylva.scene import scene_index
from conftest import SAMPLES, run_sylva
from helpers_stages import box_asset, stage_with_volumes

from sylva.render import volume  # noqa: E402  (the reference renderer, a library)


def test_upscale_is_exact_on_a_linear_ramp_and_keeps_a_constant():
    # bilinear between pixel centres reproduces a linear function wherever it interpolates:
    # output centre x_out maps to (x_out + 0.5) * w / W - 0.5 in input pixels
    w, W = 8, 32
    ramp = np.tile(np.arange(w, dtype=np.float32) * 3.0 + 1.0, (5, 1))
    up = volume.upscale(ramp, 20, W)
    x = (np.arange(W) + 0.5) * w / W - 0.5
    inside = (x >= 0) & (x <= w - 1)
    np.testing.assert_allclose(up[:, inside], np.tile(x[inside] * 3.0 + 1.0, (20, 1)), rtol=0, atol=1e-5)
    np.testing.assert_allclose(up[:, ~inside], np.where(x[~inside] < 0, 1.0, (w - 1) * 3.0 + 1.0)[None].repeat(20, 0))
    rgb = np.full((3, 4, 3), (0.25, 0.5, 2.0), np.float32)
    np.testing.assert_array_equal(volume.upscale(rgb, 7, 9), np.full((7, 9, 3), (0.25, 0.5, 2.0), np.float32))


def test_nearest_upscale_only_copies_source_depths():
    rng = np.random.default_rng(3)
    depth = rng.uniform(1, 100, (6, 10)).astype(np.float32)
    up = volume.upscale(depth, 12, 20, nearest=True)
    assert set(np.unique(up)) <= set(np.unique(depth))
    np.testing.assert_array_equal(up[::2, ::2], depth)     # 2x: each source pixel fills its 2 x 2 block


def test_upscale_matches_openimageio():
    rng = np.random.default_rng(7)
    small = rng.uniform(0, 1, (9, 16, 3)).astype(np.float32)
    ours = volume.upscale(small, 18, 32)
    theirs = _oiio_bilinear(small, 32, 18)
    np.testing.assert_allclose(ours, theirs, atol=2e-6)


def _oiio_bilinear(image, width, height):
    """OpenImageIO's bilinear resample (pixel centres aligned, edges clamped)."""
    dst = oiio.ImageBuf(oiio.ImageSpec(width, height, image.shape[2], oiio.FLOAT))
    assert oiio.ImageBufAlgo.resample(dst, oiio.ImageBuf(np.ascontiguousarray(image)), interpolate=True)
    return dst.get_pixels(oiio.FLOAT)


def _box_stage(tmp_path, res=(32, 32), sky=(0, 0, 0)):
    path, dims = box_asset(tmp_path, n=9, color=(0.7, 0.5, 0.3))
    return stage_with_volumes(tmp_path, [(path, dims, None)], eye=(6, -5, 4), target=(1, 1, 1), sun=(0.3, 0.2, 1),
                              sky=sky, res=res, ground=True)


def test_a_scaled_render_is_the_smaller_render_scaled_up(tmp_path):
    stage = _box_stage(tmp_path)
    half = volume.render(scene_index.read_scene(stage, 0, resolution=(16, 16)), {})
    scaled = volume.render(scene_index.read_scene(stage, 0), {"resolution_scale": 0.5})
    assert scaled["color"].shape == (32, 32, 3) and scaled["depth"].shape == (32, 32)
    np.testing.assert_allclose(scaled["color"], _oiio_bilinear(half["color"], 32, 32), atol=1e-5)
    assert set(np.unique(scaled["depth"])) <= set(np.unique(half["depth"]))
    assert scaled["stats"]["samples"] == half["stats"]["samples"]     # a quarter of the rays were cast


@pytest.mark.parametrize("key, value", [("resolution_scale", 0), ("resolution_scale", 1.5),
                                        ("resolution_scale", float("nan")), ("sky_seed", -1), ("sky_seed", 1.5),
                                        ("sky_seed", float("inf")), ("sky_seed", True), ("sky_seed", 2 ** 40)])
def test_bad_scale_or_seed_is_refused_by_name(key, value):
    with pytest.raises(InputError, match=key):
        volume._settings({key: value})


def test_the_dome_seed_turns_only_the_exact_sums(tmp_path):
    stage = _box_stage(tmp_path, res=(24, 24), sky=(0.4, 0.5, 0.7))
    scene = scene_index.read_scene(stage, 0)
    base = volume.render(scene, {"sky_exact_above": 0.0})["color"]       # every sample sums its own dome
    np.testing.assert_array_equal(volume.render(scene, {"sky_exact_above": 0.0, "sky_seed": 0})["color"], base)
    other = volume.render(scene, {"sky_exact_above": 0.0, "sky_seed": 1})["color"]
    assert np.abs(other - base).max() > 1e-4                           # another turning ...
    assert abs(float(other.mean()) / float(base.mean()) - 1) < 0.01    # ... of the same converged sum
    grid = {"sky_shadows": "grid", "sun_shadows": "grid"}              # no random sums: no seed shows
    np.testing.assert_array_equal(volume.render(scene, {**grid, "sky_seed": 5})["color"],
                                  volume.render(scene, grid)["color"])


def _header(path):
    inp = oiio.ImageInput.open(str(path))
    try:
        return inp.spec().getattribute("sylva:delegateSettings")
    finally:
        inp.close()


def test_quality_presets_are_their_settings_and_s_goes_over_them(tmp_path):
    stage = SAMPLES / "single_tree.usda"
    common = ["render", stage, "--method", "volume", "--res", 24, 24, "-q"]
    run_sylva(*common, "--quality", "preview", "-o", tmp_path / "p.####.exr", check=0)
    spelt = ["-s", "sun_shadows=grid", "-s", "sky_shadows=grid", "-s", "step=1", "-s", "light_step=1"]
    run_sylva(*common, *spelt, "-o", tmp_path / "s.####.exr", check=0)
    a = oiio.ImageBuf(str(tmp_path / "p.0001.exr")).get_pixels(oiio.FLOAT)
    b = oiio.ImageBuf(str(tmp_path / "s.0001.exr")).get_pixels(oiio.FLOAT)
    np.testing.assert_array_equal(a, b)
    run_sylva(*common, "--quality", "draft", "-s", "step=3", "-o", tmp_path / "d.####.exr", check=0)
    settings = json.loads(_header(tmp_path / "d.0001.exr"))
    assert settings["step"] == 3 and settings["resolution_scale"] == 0.5 and settings["sky_shadows"] == "grid"


@pytest.mark.parametrize("extra, names", [(["--quality", "best"], "--quality best"),
                                          (["--quality", "draft", "--method", "impostor"], "--quality draft")])
def test_an_unknown_preset_or_a_method_without_presets_stops_before_any_work(tmp_path, extra, names):
    argv = ["render", SAMPLES / "single_tree.usda", "--res", 16, 16, "-o", tmp_path / "x.####.exr", *extra]
    if "--method" not in extra:
        argv += ["--method", "volume"]
    proc = run_sylva(*argv, check=2)
    assert names in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())
