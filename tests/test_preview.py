"""`sylva preview` off screen (EGL or OSMesa, whichever VTK has): the trees
where the shot camera puts them, as the reference render sees them."""
import numpy as np
from pxr import Gf

from sylva.io import imageio
from helpers_stages import box_asset, stage_with_volumes
from conftest import SAMPLES, run_sylva


def _box_stage(tmp_path, name="box"):
    path, dims = box_asset(tmp_path, n=9, value=40.0, color=(0.9, 0.5, 0.2))
    xf = Gf.Matrix4d().SetTranslate(Gf.Vec3d(0.8, -1.5, 0.2))         # off the view axis
    stage = stage_with_volumes(tmp_path, [(path, dims, xf)], (10.0, -8.0, 4.0), (0.0, 0.0, 1.0), res=(96, 64),
                               focal=35.0, aperture=24.0, sun=(1.0, -0.8, 0.6), sun_intensity=3.0)   # lit as seen
    stage.GetRootLayer().Export(str(tmp_path / f"{name}.usda"))
    return tmp_path / f"{name}.usda"


def _read_png(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    px = inp.read_image(format=oiio.UINT8)
    inp.close()
    return np.asarray(px)


def test_preview_shows_the_tree_where_the_render_puts_it(tmp_path):
    stage = _box_stage(tmp_path)
    proc = run_sylva("preview", stage, "--frame", "0", "--screenshot", tmp_path / "p.png", check=0)
    assert "Traceback" not in proc.stderr and not [l for l in proc.stderr.splitlines() if "WARN" in l]
    img = _read_png(tmp_path / "p.png")
    assert img.shape == (64, 96, 3)
    # no ground and no dome on this stage: the background is black
    seen = img.astype(float).sum(-1) > 30
    run_sylva("render", stage, "--method", "volume", "--frames", "0", "-o", tmp_path / "r.####.exr", "-q", check=0)
    alpha = imageio.read_exr(tmp_path / "r.0000.exr")[0]["A"]
    drawn = alpha > 0.5
    iou = (seen & drawn).sum() / (seen | drawn).sum()
    assert drawn.sum() > 150 and iou > 0.8, iou               # measured 0.9+
    assert img[seen].mean(0)[0] > img[seen].mean(0)[2]        # the box's orange, not grey


def test_overview_and_impostors_screenshots(tmp_path):
    stage = _box_stage(tmp_path)
    run_sylva("preview", stage, "--frame", "0", "--view", "overview", "--screenshot", tmp_path / "o.png", check=0)
    over = _read_png(tmp_path / "o.png")
    o = over.astype(float)
    frustum = (o[..., 0] > 150) & (o[..., 1] < 100) & (o[..., 2] < 100)      # its red
    box = (o[..., 0] > 100) & (o[..., 1] > 0.5 * o[..., 0]) & (o[..., 2] < 0.8 * o[..., 1])   # orange
    assert frustum.sum() > 10 and box.sum() > 10, (frustum.sum(), box.sum())
    run_sylva("preview", stage, "--frame", "0", "--screenshot", tmp_path / "p.png", check=0)
    run_sylva("preview", stage, "--frame", "0", "--impostors", "--screenshot", tmp_path / "i.png", "--bake-dir",
              tmp_path / "bake", "--emit-dir", tmp_path / "emit", check=0)
    assert (tmp_path / "emit" / "box.emit.usda").is_file()
    plain, bb = _read_png(tmp_path / "p.png").astype(float), _read_png(tmp_path / "i.png").astype(float)
    tree, billboard = plain.sum(-1) > 30, bb.sum(-1) > 30
    # the billboard stands where the volume does, and looks like it (its view texture)
    iou = (tree & billboard).sum() / (tree | billboard).sum()
    assert iou > 0.75, iou
    # in the tree's colour (its chromaticity: the billboard holds lit radiance, the volume its albedo)
    chroma = lambda px: (px / px.sum(-1, keepdims=True)).mean(0)  # noqa: E731
    both = tree & billboard
    assert np.abs(chroma(bb[both]) - chroma(plain[both])).max() < 0.06, (chroma(bb[both]), chroma(plain[both]))


def test_bad_preview_input_is_one_line(tmp_path):
    proc = run_sylva("preview", SAMPLES / "single_tree.usda", "--screenshot", tmp_path / "x.jpg")
    assert proc.returncode == 2 and "--screenshot" in proc.stderr and len(proc.stderr.splitlines()) == 1
    proc = run_sylva("preview", SAMPLES / "single_tree.usda", "--camera", "/Nope", "--screenshot", tmp_path / "x.png")
    assert proc.returncode == 2 and "/Nope" in proc.stderr
