"""Blender Cycles, the frontier's outside peer (benchmarks/peer_cycles.py), renders
what Sylva's reference renders: the sample tree exported through Sylva's VDB
writer and scene records, rendered by Cycles at 64 samples, against Sylva's
converged volume render of the same stage. Cycles is not in the test install
(`make bench-peer` makes .venv-peer): without it the test is skipped."""
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, SAMPLES, run_sylva

sys.path.insert(0, str(REPO / "benchmarks"))
import peer_cycles  # noqa: E402

pytestmark = pytest.mark.skipif(not peer_cycles.PEER_PYTHON.exists(),
                                reason="Blender Cycles is not installed (make bench-peer makes .venv-peer)")


def _channels(path):
    from sylva.io import imageio

    ch = imageio.read_exr(path)[0]
    return np.stack([ch[c] for c in "RGB"], -1), ch


def _ground_depth(camera) -> np.ndarray:
    """Per pixel centre, the camera depth at which the ray meets the ground plane z = 0
    (inf where it does not): the closed form, from the camera record."""
    w, h = camera.width, camera.height
    u = (np.arange(w) + 0.5) / w - 0.5
    v = 0.5 - (np.arange(h) + 0.5) / h
    x = u[None, :] * camera.h_aperture / camera.focal_length + camera.h_offset / camera.focal_length
    y = v[:, None] * camera.v_aperture / camera.focal_length + camera.v_offset / camera.focal_length
    m = np.asarray(camera.to_world)
    dz = m[2, 0] * x + m[2, 1] * y - m[2, 2]        # world z of the ray (x, y, -1) in camera space
    depth = -m[2, 3] / dz
    return np.where(depth > 0, depth, np.inf)


@pytest.mark.slow
def test_cycles_renders_the_exported_tree_as_sylvas_reference(tmp_path):
    res = (64, 64)
    scene_json = peer_cycles.export(SAMPLES / "single_tree.usda", [1.0], tmp_path / "scene", res)
    info = peer_cycles.run_cycles(scene_json, [1.0], [64], "off", tmp_path / "cycles")
    cycles, _ = _channels(Path(info["points"][0]["frames"][0]["file"]))
    run_sylva("render", SAMPLES / "single_tree.usda", "--frames", "1", "--res", *res, "--method", "volume",
              "-o", tmp_path / "ref.####.exr", "-q", check=0)
    ref, ch = _channels(tmp_path / "ref.0001.exr")
    from scipy import ndimage

    from sylva.scene import scene_index

    camera = scene_index.read_cameras(scene_index.open_stage(SAMPLES / "single_tree.usda"), [1.0], resolution=res)[0]
    ground = _ground_depth(camera)
    # the tree: opaque pixels well in front of the ground; the ground: pixels at its depth; the sky: empty
    tree = (ch["A"] > 0.5) & (ch["Z"] < 0.9 * ground)
    bare = (ch["A"] > 0.999) & (np.abs(ch["Z"] - ground) < 1e-3 * ground)
    # the sky two pixels clear of anything else (the ground's far edge at the horizon lands a
    # fraction of a pixel apart in the two renderers' sub-pixel sampling)
    sky = ~ndimage.binary_dilation(ch["A"] >= 1e-3, iterations=2)
    assert tree.sum() > 300 and bare.sum() > 300 and sky.sum() > 50, (tree.sum(), bare.sum(), sky.sum())
    # the tree's light, channel by channel: sigma_t, albedo, phase, the sun's and the dome's
    # units agree (Cycles' noise on a mean over the tree: ~0.5%)
    ratio = cycles[tree].mean(0) / ref[tree].mean(0)
    assert np.all(np.abs(ratio - 1) < 0.02), ratio
    # the ground's Lambert shading under the sun, the dome and the tree's shadow
    ratio = cycles[bare].mean(0) / ref[bare].mean(0)
    assert np.all(np.abs(ratio - 1) < 0.02), ratio
    # the dome seen directly
    ratio = cycles[sky].mean(0) / ref[sky].mean(0)
    assert np.all(np.abs(ratio - 1) < 0.005), ratio
