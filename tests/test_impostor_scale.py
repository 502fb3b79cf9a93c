"""The impostor method at a fraction of the resolution (-s resolution_scale),
as a user asks for it from the CLI: the frame is the smaller frame scaled up
(checked against OpenImageIO's resampler), its bake is the smaller frame's
bake, and what cannot be scaled is refused by name before any work."""
import re

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import SAMPLES, run_sylva

STAGE = SAMPLES / "single_tree.usda"


def _pixels(path):
    return oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)


def _channels(path):
    buf = oiio.ImageBuf(str(path))
    return list(buf.spec().channelnames), buf.get_pixels(oiio.FLOAT)


def _oiio_bilinear(image, width, height):
    """OpenImageIO's bilinear resample (pixel centres aligned, edges clamped)."""
    dst = oiio.ImageBuf(oiio.ImageSpec(width, height, image.shape[2], oiio.FLOAT))
    assert oiio.ImageBufAlgo.resample(dst, oiio.ImageBuf(np.ascontiguousarray(image)), interpolate=True)
    return dst.get_pixels(oiio.FLOAT)


def _tiles(stderr):
    """(tiles, texels across) of each tree the render baked (not those it found up to date)."""
    return [(int(n), int(r)) for n, r in re.findall(r": baked .*?(\d+) tiles of (\d+)\^2", stderr)]


@pytest.mark.parametrize("extra", [[], ["-s", "near_radii=50"]], ids=["impostors", "near trees as volume"])
def test_a_scaled_impostor_frame_is_the_smaller_frame_scaled_up(tmp_path, extra):
    common = ["render", STAGE, "--frames", "1", "--exr-compression", "none", "--no-preview", *extra]
    small = run_sylva(*common, "--res", 32, 24, "--bake-dir", tmp_path / "bs", "-o", tmp_path / "s.####.exr",
                      check=0)
    scaled = run_sylva(*common, "--res", 64, 48, "-s", "resolution_scale=0.5", "--bake-dir", tmp_path / "bh",
                       "-o", tmp_path / "h.####.exr", check=0)
    full = run_sylva(*common, "--res", 64, 48, "--bake-dir", tmp_path / "bf", "-o", tmp_path / "f.####.exr",
                     check=0)
    names, a = _channels(tmp_path / "s.0001.exr")
    names_h, h = _channels(tmp_path / "h.0001.exr")
    assert names == names_h and a.shape[:2] == (24, 32) and h.shape[:2] == (48, 64)
    colour = [names.index(c) for c in ("R", "G", "B", "A")]
    z = names.index("Z")
    # the tree is there, and the frame is the 32x24 frame bilinearly scaled up
    assert a[..., names.index("A")].max() > 0.5
    np.testing.assert_allclose(h[..., colour], _oiio_bilinear(a[..., colour], 64, 48), rtol=1e-3, atol=1e-5)
    # depth the nearest source pixel (2x: each fills its 2 x 2 block), never a blend of two
    np.testing.assert_array_equal(h[::2, ::2, z], a[..., z])
    np.testing.assert_array_equal(h[1::2, 1::2, z], a[..., z])
    # the bake follows the rendered size: the 32x24 frame's tiles, coarser than the 64x48 frame's
    (n_s, r_s), = _tiles(small.stderr)
    (n_h, r_h), = _tiles(scaled.stderr)
    (n_f, r_f), = _tiles(full.stderr)
    assert (n_h, r_h) == (n_s, r_s) and r_h < r_f


def test_a_scaled_shot_keeps_each_frame_the_smaller_frame_scaled_up(tmp_path):
    """Consecutive frames of one process, the bake shared: each frame scaled."""
    common = ["render", STAGE, "--frames", "1:3", "--exr-compression", "none", "--no-preview"]
    run_sylva(*common, "--res", 40, 30, "--bake-dir", tmp_path / "bs", "-o", tmp_path / "s.####.exr", check=0)
    run_sylva(*common, "--res", 80, 60, "-s", "resolution_scale=0.5", "--bake-dir", tmp_path / "bh",
              "-o", tmp_path / "h.####.exr", check=0)
    for f in (1, 2, 3):
        a, h = _pixels(tmp_path / f"s.{f:04d}.exr"), _pixels(tmp_path / f"h.{f:04d}.exr")
        np.testing.assert_allclose(h[..., :4], _oiio_bilinear(a[..., :4], 80, 60), rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("args, named", [
    (["-s", "resolution_scale=0"], "resolution_scale"),
    (["-s", "resolution_scale=1.5"], "resolution_scale"),
    (["-s", "resolution_scale=nan"], "resolution_scale"),
    (["-s", "resolution_scale=0.5", "--deep"], "resolution_scale"),
])
def test_a_bad_scale_is_refused_by_name_before_any_work(tmp_path, args, named):
    proc = run_sylva("render", STAGE, "--res", 32, 32, *args, "--bake-dir", tmp_path / "bake",
                     "-o", tmp_path / "x.####.exr")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and named in lines[0], proc.stderr
    assert not list(tmp_path.rglob("*.exr")) and not (tmp_path / "bake").exists()


def test_a_bake_for_the_smaller_size_serves_the_scaled_render(tmp_path):
    """`sylva bake --res` at the rendered size (as benchmarks/frontier.py bakes
    a scaled point) is the bake a scaled `sylva render` asks for: nothing is
    baked again inside the render."""
    baked = run_sylva("bake", STAGE, "--res", 32, 24, "--bake-dir", tmp_path / "bake", check=0)
    (n, r), = _tiles(baked.stdout + baked.stderr)
    proc = run_sylva("render", STAGE, "--frames", "1", "--res", 64, 48, "-s", "resolution_scale=0.5",
                     "--bake-dir", tmp_path / "bake", "-o", tmp_path / "h.####.exr", check=0)
    assert f"oak: up to date: {n} tiles of {r}^2" in proc.stderr and not _tiles(proc.stderr), proc.stderr
    proc = run_sylva("render", STAGE, "--frames", "1", "--res", 64, 48, "--bake-dir", tmp_path / "bake",
                     "-o", tmp_path / "f.####.exr", check=0)
    assert _tiles(proc.stderr), proc.stderr          # the full size needs finer tiles: baked again
