"""Deep EXR output: each pixel's depth-sorted samples, read back by OpenEXR's
own Python bindings (not OpenImageIO, which writes them), flattened here
front to back and held against the flat EXR; a holdout against a real
occluder rendered in the scene."""
import numpy as np
import OpenEXR
import pytest
from pxr import Gf, UsdGeom

from conftest import SAMPLES, run_sylva
from helpers_stages import box_asset, stage_with_volumes
from sylva.jobs import bake as bake_mod
from sylva.io import imageio
from sylva.plugins.impostor import shot as shot_mod

EYE, TARGET = (-8.0, 0.9, 1.6), (4.0, 1.0, 1.4)
CARD_Z = 10.5                  # camera depth between the first tree (x 0..2) and the second (x 3..5)


def _blob(n=9, seed=0):
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij"), -1)
    return (np.clip(1.0 - np.linalg.norm(g, axis=-1), 0, 1) * (0.6 + 0.8 * rng.random((n,) * 3))).astype(np.float32)


def _stage(tmp, sky=(0.0, 0.0, 0.0), plane=False):
    """Three lumpy trees in a row along the view, a ground, the sun behind the camera;
    plane: a black card square to the view at camera depth CARD_Z, in the gap after the first tree."""
    vols = []
    for i, x in enumerate((0.0, 3.0, 6.0)):
        path, dims = box_asset(tmp, f"t{i}", density=_blob(seed=i), color=(0.3 + 0.2 * i, 0.6, 0.2))
        vols.append((path, dims, Gf.Matrix4d().SetTranslate(Gf.Vec3d(x, 0.0, 0.0))))
    stage = stage_with_volumes(tmp, vols, EYE, TARGET, sun=(-0.6, -0.3, 0.75), sky=sky, ground=True,
                               res=(48, 36), focal=30.0, aperture=3.6, gamma=2.0)
    if plane:
        fwd = np.subtract(TARGET, EYE) / np.linalg.norm(np.subtract(TARGET, EYE))
        right = np.cross(fwd, (0, 0, 1))
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        c = np.asarray(EYE) + CARD_Z * fwd
        card = UsdGeom.Mesh.Define(stage, "/World/Holdout")
        card.CreatePointsAttr([Gf.Vec3f(*map(float, c + 60 * (a * right + b * up)))
                               for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        card.CreateFaceVertexCountsAttr([4])
        card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        card.CreateDisplayColorAttr([Gf.Vec3f(0, 0, 0)])
    path = tmp / ("plane.usda" if plane else "stage.usda")
    stage.GetRootLayer().Export(str(path))
    return path


def _read_deep(path):
    """(count (H, W), samples (N, 6): R G B A Z ZBack in pixel order) through OpenEXR."""
    part = OpenEXR.File(str(path), separate_channels=True).parts[0]
    assert part.type() == OpenEXR.Storage.deepscanline
    chans = [part.channels[c].pixels for c in ("R", "G", "B", "A", "Z", "ZBack")]
    h, w = chans[0].shape
    count = np.array([[len(chans[0][y, x]) for x in range(w)] for y in range(h)])
    samples = np.concatenate([np.stack([c[y, x] for c in chans], -1) for y in range(h) for x in range(w)])
    return count, samples


def _flatten(count, samples, z_max=np.inf):
    """Front-to-back over of each pixel's samples that end in front of z_max."""
    h, w = count.shape
    out = np.zeros((h * w, 4))
    k = 0
    for p, n in enumerate(count.ravel()):
        T = 1.0
        for s in samples[k:k + n]:
            if s[5] <= z_max:
                out[p, :3] += T * s[:3]
                out[p, 3] += T * s[3]
                T *= 1.0 - s[3]
        k += n
    return out.reshape(h, w, 4)


def _flat(path):
    part = OpenEXR.File(str(path), separate_channels=True).parts[0]
    return np.stack([part.channels[c].pixels for c in "RGBA"], -1).astype(np.float64)


def _check_tidy(count, samples, cap):
    assert count.max() <= cap
    assert np.all(samples[:, 5] >= samples[:, 4])
    k = 0
    for n in count.ravel():
        z = samples[k:k + n, 4]
        assert np.all(np.diff(z) >= 0)
        k += n


def test_volume_deep_flattens_to_the_flat_exr(tmp_path):
    stage = _stage(tmp_path, sky=(0.3, 0.4, 0.6))
    run_sylva("render", stage, "--method", "volume", "--deep", "64", "-q", "-o", tmp_path / "v.####.exr", check=0)
    count, samples = _read_deep(tmp_path / "v.0001.deep.exr")
    _check_tidy(count, samples, 64)
    assert np.any(samples[:, 5] > samples[:, 4])         # volume samples span their stretch of the ray
    flat = _flat(tmp_path / "v.0001.exr")
    assert flat[..., 3].min() < 0.99 and count.max() > 3       # sky and trees both in view
    assert np.abs(_flatten(count, samples) - flat).max() <= 1e-4
    header = OpenEXR.File(str(tmp_path / "v.0001.deep.exr")).header()
    assert "worldToCamera" in header and "framesPerSecond" in header


def test_a_holdout_plane_occludes_exactly_what_lies_behind_it(tmp_path):
    """The deep image held out at a depth in the gap between trees, against the same
    scene rendered flat with a black card at that depth: the same colour."""
    run_sylva("render", _stage(tmp_path), "--method", "volume", "--deep", "256", "-q",
              "-o", tmp_path / "d.####.exr", check=0)
    run_sylva("render", _stage(tmp_path, plane=True), "--method", "volume", "-q", "-o", tmp_path / "p.####.exr",
              check=0)
    count, samples = _read_deep(tmp_path / "d.0001.deep.exr")
    straddle = (samples[:, 4] < CARD_Z) & (samples[:, 5] > CARD_Z)
    assert not straddle.any(), "a sample straddles the card: the gap is not empty"
    held = _flatten(count, samples, CARD_Z)
    with_card = _flat(tmp_path / "p.0001.exr")
    full = _flatten(count, samples)
    assert np.abs(full[..., :3] - held[..., :3]).max() > 0.05          # the card hides trees and ground
    assert np.abs(held[..., :3] - with_card[..., :3]).max() <= 1e-4


@pytest.fixture(scope="module")
def small_bake(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("deep")
    bake_mod.bake(SAMPLES / "forest.usda", "55", bake_dir=tmp / "bake", resolution=(96, 54), max_resolution=32,
                  out=lambda m: None)
    return tmp / "bake"


@pytest.mark.parametrize("mode, cap", [("blend", 64), ("paper", 64), ("blend", 2)])
def test_impostor_deep_flattens_to_its_flat_frame(small_bake, tmp_path, mode, cap):
    """cap 2: rays that meet more trees merge the rest into their last sample."""
    job = shot_mod.Shot(SAMPLES / "forest.usda", small_bake, mode=mode, resolution=(96, 54), say=lambda m: None)
    aovs, _ = job.render(55, deep=cap)
    count, samples = aovs["deep"]
    _check_tidy(count, samples, cap)
    assert count.max() == cap if cap < 3 else count.max() >= 3      # several trees along some rays
    path = imageio.write_deep_exr(tmp_path / "f.deep.exr", count, samples)
    count2, samples2 = _read_deep(path)
    assert np.array_equal(count2, count) and np.array_equal(samples2, samples)
    flat = np.concatenate([aovs["color"], aovs["alpha"][..., None]], -1)
    assert np.abs(_flatten(count, samples) - flat).max() <= 1e-4


@pytest.mark.parametrize("args, message", [
    (["--deep", "-s", "subsamples=2"], "subsamples=2 must be 1"),
    (["--deep", "5000"], "--deep 5000"),
    (["--deep", "-1"], "--deep -1"),
])
def test_bad_deep_options_stop_before_any_work(tmp_path, args, message):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--method", "volume", "-q", *args,
                     "-o", tmp_path / "x.####.exr")
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not list(tmp_path.iterdir())
