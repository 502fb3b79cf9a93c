"""EXR and PNG output: named channels, metadata, half floats, atomic writes."""
import numpy as np
import pytest

from sylva.io import imageio
from sylva.errors import InputError


def _aovs(h=6, w=8):
    rng = np.random.default_rng(4)
    return {"color": rng.random((h, w, 3), dtype=np.float32), "alpha": rng.random((h, w), dtype=np.float32),
            "depth": rng.random((h, w), dtype=np.float32) * 100}


def test_exr_round_trip_with_metadata(tmp_path):
    aovs = _aovs()
    path = imageio.write_exr(tmp_path / "f.exr", aovs, ("color", "alpha", "depth"),
                             {"method": "volume", "frame": 7.0, "timings": {"render_seconds": 1.5}})
    chans, attrs = imageio.read_exr(path)
    assert list(chans) == ["R", "G", "B", "A", "Z"]
    np.testing.assert_array_equal(chans["G"], aovs["color"][..., 1])
    np.testing.assert_array_equal(chans["Z"], aovs["depth"])
    assert attrs["sylva:method"] == "volume" and attrs["sylva:frame"] == 7.0
    assert '"render_seconds": 1.5' in attrs["sylva:timings"]
    assert [p.name for p in tmp_path.iterdir()] == ["f.exr"]


def test_half_float_and_subset_of_vars(tmp_path):
    aovs = _aovs()
    imageio.write_exr(tmp_path / "h.exr", aovs, ("alpha",), half=True)
    chans, _ = imageio.read_exr(tmp_path / "h.exr")
    assert list(chans) == ["A"]
    np.testing.assert_allclose(chans["A"], aovs["alpha"], atol=1e-3)


def test_half_floats_with_depth_kept_float(tmp_path):
    aovs = _aovs()
    imageio.write_exr(tmp_path / "m.exr", aovs, ("color", "alpha", "depth"), half=True, float_channels=("Z",))
    chans, _ = imageio.read_exr(tmp_path / "m.exr")
    np.testing.assert_array_equal(chans["Z"], aovs["depth"])                       # float: exact
    np.testing.assert_array_equal(chans["A"], aovs["alpha"].astype(np.float16))    # half: rounded
    assert not np.array_equal(chans["A"], aovs["alpha"])


def test_unknown_var_and_unwritable_place_leave_nothing(tmp_path):
    with pytest.raises(InputError, match="not one Sylva makes"):
        imageio.write_exr(tmp_path / "x.exr", _aovs(), ("normals",))
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(InputError, match="cannot write output"):
        imageio.write_exr(blocker / "x.exr", _aovs())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_png_preview_is_srgb_of_the_clipped_linear_colour(tmp_path):
    rgb = np.zeros((2, 2, 3), np.float32)
    rgb[0, 0] = 1.0
    rgb[0, 1] = 0.5
    rgb[1, 0] = 7.0                          # clipped
    out = imageio.to_display(rgb)
    assert out[0, 0].tolist() == [255] * 3 and out[1, 0].tolist() == [255] * 3
    assert out[0, 1, 0] == round((1.055 * 0.5 ** (1 / 2.4) - 0.055) * 255)
    imageio.write_png(tmp_path / "p.png", rgb)
    import OpenImageIO as oiio

    back = oiio.ImageInput.open(str(tmp_path / "p.png"))
    try:                                     # lossless, whatever filter and level write it
        assert np.array_equal(back.read_image(oiio.UINT8), out)
    finally:
        back.close()
    noisy = np.random.default_rng(3).random((37, 53, 3), dtype=np.float32) ** 2.2
    imageio.write_png(tmp_path / "n.png", noisy)
    back = oiio.ImageInput.open(str(tmp_path / "n.png"))
    try:
        assert np.array_equal(back.read_image(oiio.UINT8), imageio.to_display(noisy))
    finally:
        back.close()


def test_truncated_exr_is_an_input_error(tmp_path):
    path = imageio.write_exr(tmp_path / "f.exr", _aovs(64, 64))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match="f.exr"):
        imageio.read_exr(path)


def test_header_whole_numbers_beyond_32_bits_are_kept(tmp_path):
    # a heavy frame takes billions of samples: an EXR int attribute holds 32 bits, so such a
    # count is written as a float rather than failing the frame (std::bad_cast in OpenImageIO)
    path = imageio.write_exr(tmp_path / "f.exr", {"color": np.zeros((2, 2, 3), np.float32)}, ("color",),
                             {"samples": 5_000_000_123, "small": 7, "flag": True, "x": np.float64(0.25)})
    _, attrs = imageio.read_exr(path)
    assert attrs["sylva:samples"] == pytest.approx(5_000_000_123, rel=1e-7)
    assert attrs["sylva:small"] == 7 and attrs["sylva:flag"] == 1 and attrs["sylva:x"] == 0.25
