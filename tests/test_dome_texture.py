"""A textured DomeLight (inputs:texture:file, lat-long): units, orientation and
the light it gives, against closed forms over directions."""
import math

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux

from conftest import run_sylva
from helpers_stages import box_asset, stage_with_volumes
from sylva.io import imageio
from sylva.render import volume
from sylva.scene import scene_index


def _latlong(tmp_path, fn, h=128, name="sky.exr"):
    """A lat-long map of radiance fn(x, y, z) (map frame, +Y the pole) made from
    the OpenEXR convention itself: pixel (i, j) has latitude pi/2 - pi i/(h-1)
    and longitude pi - 2 pi j/(w-1); latitude 0 longitude 0 is +Z, longitude
    pi/2 is +X."""
    w = 2 * h
    lat = np.pi / 2 - np.pi * np.arange(h) / (h - 1)
    lon = np.pi - 2 * np.pi * np.arange(w) / (w - 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    x, y, z = np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)
    img = np.ascontiguousarray(np.stack(fn(x, y, z), axis=-1), np.float32)
    path = tmp_path / name
    imageio.write_exr_pixels(path, img, ("R", "G", "B"))
    return path


def _texture(stage, path, pole=None, spin=None):
    """The stage's dome gets the texture; pole: DomeLight_1's poleAxis instead."""
    prim = stage.GetPrimAtPath("/Sky")
    if pole is not None:
        prim.SetTypeName("DomeLight_1")
        prim.CreateAttribute("poleAxis", Sdf.ValueTypeNames.Token).Set(pole)
    UsdLux.DomeLight(prim).CreateTextureFileAttr(Sdf.AssetPath(str(path)))
    UsdLux.DomeLight(prim).CreateTextureFormatAttr("latlong")
    if spin is not None:
        UsdGeom.Xformable(prim).AddRotateZOp().Set(spin)
    return stage


def _render(stage, **settings):
    return volume.render(scene_index.read_scene(stage, 0), settings)


def _ray_dirs(scene):
    cam = scene.camera
    W, H = cam.width, cam.height
    u = ((np.arange(W) + 0.5) / W - 0.5) * cam.h_aperture
    v = (0.5 - (np.arange(H) + 0.5) / H) * cam.v_aperture
    uu, vv = np.meshgrid(u, v)
    d = np.stack([uu, vv, np.full_like(uu, -cam.focal_length)], -1)
    d = d @ np.asarray(cam.to_world)[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("pole,spin", [(None, None), ("Z", None), ("Z", 90.0), ("scene", None)])
def test_the_sky_behind_is_the_map_in_each_rays_direction(tmp_path, pole, spin):
    # radiance linear in the map frame's axes: a pixel of sky is the map in its
    # ray's direction, in the frame UsdLux gives the light (pole +Y of the light,
    # or +Z of a Z-up stage / poleAxis Z, turned by the light's transform)
    path = _latlong(tmp_path, lambda x, y, z: (1 + 0.5 * x, 1 + 0.5 * y, 1 + 0.5 * z))
    stage = stage_with_volumes(tmp_path, [], eye=(0.0, 0.0, 0.0), target=(1.0, 0.3, 0.4), sky=(1, 1, 1),
                               res=(24, 24), aperture=60.0, focal=20.0)
    _texture(stage, path, pole, spin)
    scene = scene_index.read_scene(stage, 0)
    # a pole off the stage's up axis (a DomeLight's +Y on this Z-up stage) is legal but noted
    assert any("pole 90 degrees" in n for n in scene.notes) == (pole is None)
    out = volume.render(scene)["color"]
    d = _ray_dirs(scene)                         # world directions
    if pole is None:
        m = d                                    # DomeLight: the map's +Y is the light's (and world's) +Y
    else:
        # a quarter turn about X takes the map's +Y to +Z: map = (x, -z... ) inverted
        m = np.stack([d[..., 0], d[..., 2], -d[..., 1]], -1)
        if spin is not None:                     # the light turned by 90 degrees about Z
            c, s = math.cos(math.radians(spin)), math.sin(math.radians(spin))
            w = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)
            m = np.stack([w[..., 0], w[..., 2], -w[..., 1]], -1)
    expect = 1 + 0.5 * m
    np.testing.assert_allclose(out, expect, atol=2e-3)


def test_a_constant_map_lights_as_the_constant_dome(tmp_path):
    # the same radiance from a file or from inputs:color: every term (trees'
    # dome light, ground, background) the same, grid and per-sample sums alike
    rng = np.random.default_rng(2)
    d = (rng.random((12, 12, 12)) > 0.5).astype(np.float32)
    d[0] = d[-1] = d[:, 0] = d[:, -1] = d[:, :, 0] = d[:, :, -1] = 0
    box, dims = box_asset(tmp_path, name="blob", density=d, color=(0.8, 0.6, 0.4))
    rad = (0.3, 0.5, 0.7)
    path = _latlong(tmp_path, lambda x, y, z: tuple(np.full_like(x, r) for r in rad), h=16)
    view = dict(eye=(8.0, -6.0, 5.0), target=(1.5, 1.5, 1.5), sun=(0.3, 0.2, 1.0), ground=True, res=(16, 16),
                aperture=20.0)
    plain = stage_with_volumes(tmp_path, [(box, dims, None)], sky=rad, **view)
    textured = _texture(stage_with_volumes(tmp_path, [(box, dims, None)], sky=(1, 1, 1), **view), path)
    for mode in ("grid", "exact"):
        a = _render(plain, sky_shadows=mode, sky_exact_directions=16)["color"]
        b = _render(textured, sky_shadows=mode, sky_exact_directions=16)["color"]
        np.testing.assert_allclose(b, a, rtol=2e-5, atol=1e-6)


def test_ground_sees_the_cosine_weighted_upper_sky(tmp_path):
    # radiance a + b z (z up): a white Lambert ground gets (1/pi) int (a + b z)
    # cos dw over the upper hemisphere = a + 2 b / 3
    a, b = 0.5, 0.45
    path = _latlong(tmp_path, lambda x, y, z: (a + b * y, a + b * y, a + b * y))       # map +Y = world +Z
    box, dims = box_asset(tmp_path, name="far", value=1.0)
    far = Gf.Matrix4d(1.0).SetTranslate((400.0, 400.0, 0.0))                          # a tree far away
    stage = stage_with_volumes(tmp_path, [(box, dims, far)], eye=(0.0, -3.0, 2.0), target=(0.0, 0.0, 0.0),
                               sun_intensity=0.0, sky=(1, 1, 1), ground=True, ground_size=20.0, res=(9, 9))
    _texture(stage, path, "Z")
    out = _render(stage)["color"]
    assert out[4, 4, 0] == pytest.approx(a + 2 * b / 3, rel=5e-3)


def test_a_thin_cloud_scatters_the_spheres_mean(tmp_path):
    # an optically thin box in a dome of radiance a + b z^2 (no ground): its
    # isotropic single scattering is c (1/4pi) int L dw = c (a + b / 3) per unit
    # opacity, while the sky behind it (a horizontal view) is a
    a, b, c = 0.2, 3.0, 0.9
    path = _latlong(tmp_path, lambda x, y, z: (a + b * y * y,) * 3)
    box, dims = box_asset(tmp_path, name="thin", n=9, value=0.02, color=(c, c, c))
    stage = stage_with_volumes(tmp_path, [(box, dims, None)], eye=(1.0, -12.0, 1.0), target=(1.0, 0.0, 1.0),
                               sun_intensity=0.0, sky=(1, 1, 1), res=(9, 9), aperture=1.0)
    _texture(stage, path, "Z")
    for mode in ("grid", "exact"):
        out = _render(stage, sky_shadows=mode)
        alpha = float(out["alpha"][4, 4])
        assert 0.01 < alpha < 0.05
        scattered = out["color"][4, 4, 0] - a * (1 - alpha)
        assert scattered / alpha == pytest.approx(c * (a + b / 3), rel=0.02)


@pytest.mark.parametrize("problem", ["missing", "format", "shape"])
def test_a_bad_dome_texture_is_one_line_and_exit_2(tmp_path, problem):
    stage = stage_with_volumes(tmp_path, [], eye=(0.0, -3.0, 2.0), target=(0.0, 0.0, 0.0), sky=(1, 1, 1),
                               ground=True)
    path = _latlong(tmp_path, lambda x, y, z: (x * 0 + 1,) * 3, h=8)
    if problem == "missing":
        path = tmp_path / "nowhere.exr"
    elif problem == "shape":
        imageio.write_exr_pixels(path, np.ones((8, 8, 3), np.float32), ("R", "G", "B"))
    _texture(stage, path)
    if problem == "format":
        UsdLux.DomeLight(stage.GetPrimAtPath("/Sky")).GetTextureFormatAttr().Set("angular")
    file = tmp_path / "stage.usda"
    stage.GetRootLayer().Export(str(file))
    out = tmp_path / "frames"
    proc = run_sylva("render", file, "--frames", "0", "-o", out / "f.####.exr", check=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "/Sky.inputs:texture:" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists() or not any(out.iterdir())
