"""The other trees' cover of a tree's sky (kernels/ambient, the blend mode's
neighbour sky): the cover grid against a brute force of the same directions
through boxes of uniform density (the optical depth is the density times the
chord, computed here by the slab method, not the kernels' march); the bake's
dome share against a bake of the same tree with the sun off; and a dome-lit
tree between two dense neighbours, whose impostor is as dark as the volume
renderer draws it only when the cover is applied."""
import numpy as np
import pytest
from pxr import Gf

from helpers_stages import box_asset, stage_with_volumes
from sylva.cache import Cache
from sylva.io import imageio
from sylva.jobs import bake as bake_mod
from sylva.plugins.impostor import shot as shot_mod
from sylva.method import packing, viewblend
from sylva.plugins import impostor
from sylva.scene import scene_index

SIDE = 2.0          # box_asset: 9 voxels at 0.25, density support [0, 2]^3


def _stage(tmp_path, trees, *, sun_intensity=0.0, sky=(0.5, 0.6, 0.8), eye=(1.0, -14.0, 1.0), target=(1.0, 0.0, 1.0),
           res=(48, 48), aperture=12.0, ground=False):
    """trees: (x offset, density value) of box trees in a row along x."""
    vols = []
    for k, (x, value) in enumerate(trees):
        path, dims = box_asset(tmp_path, name=f"box{k}", value=value, color=(0.6, 0.6, 0.6))
        vols.append((path, dims, Gf.Matrix4d(1.0).SetTranslateOnly(Gf.Vec3d(x, 0.0, 0.0))))
    stage = stage_with_volumes(tmp_path, vols, eye=eye, target=target, sun=(0.2, -0.5, 0.8),
                               sun_intensity=sun_intensity, sky=sky, res=res, focal=50.0, aperture=aperture,
                               ground=ground)
    out = tmp_path / "trees.usda"
    stage.GetRootLayer().Export(str(out))
    return out


def _chord(o, d, lo, hi):
    """Length of the ray o + t d, t > 0, inside the box [lo, hi] (slab method)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    t1 = np.where(np.abs(d) < 1e-15, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), t1)
    t2 = np.where(np.abs(d) < 1e-15, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), t2)
    near, far = np.minimum(t1, t2).max(), np.maximum(t1, t2).min()
    return max(0.0, far - max(near, 0.0))


def test_the_cover_grid_equals_a_brute_force_over_the_same_directions(tmp_path):
    # tree 0 thin (its own light weighs the directions), tree 1 dense beside it, tree 2 out of reach
    values = [0.6, 4.0, 4.0]
    offsets = [0.0, 3.0, 40.0]
    path = _stage(tmp_path, list(zip(offsets, values)))
    scene = scene_index.read_scene(scene_index.open_stage(path), 0.0)
    boxes = np.array([viewblend._support_local(g) for g in scene.prototypes]).reshape(-1, 6)
    np.testing.assert_allclose(boxes[:, :3], 0.0, atol=1e-9)
    np.testing.assert_allclose(boxes[:, 3:], SIDE, atol=1e-9)
    cover = impostor._neighbour_sky(scene, Cache(), np.ones(len(scene.instances), bool), boxes)
    assert cover.shape == (3,) + impostor.COVER_NODES
    dirs = packing.sphere_directions(impostor.COVER_DIRECTIONS)
    nz, ny, nx = impostor.COVER_NODES
    order = [int(np.flatnonzero(np.isclose(scene.instances.to_world[:, 0, 3], x))[0]) for x in offsets]
    lo = [np.array([x, 0.0, 0.0]) for x in offsets]
    checked = 0
    for k, inst in enumerate(order):
        for iz, z in enumerate(np.linspace(0, SIDE, nz)):
            for iy, y in enumerate(np.linspace(0, SIDE, ny)):
                for ix, x in enumerate(np.linspace(0, SIDE, nx)):
                    p = lo[k] + np.array([x, y, z])
                    num = den = 0.0
                    for d in dirs:
                        if d[2] <= 0:
                            continue            # below the tree's own ground plane
                        taus = [values[j] * _chord(p, d, lo[j], lo[j] + SIDE) for j in range(3)]
                        own = np.exp(-taus[k])
                        den += own
                        num += own * np.exp(-sum(t for j, t in enumerate(taus) if j != k))
                    want = num / den if den > 1e-12 else 1.0
                    assert cover[inst, iz, iy, ix] == pytest.approx(want, abs=2e-3), (k, x, y, z)
                    checked += 1
    assert checked == 3 * nz * ny * nx
    # the dense neighbour covers the near face of tree 0 (and tree 0 a little of tree 1): not a vacuous check;
    # the far tree sees the whole sky
    assert cover[order[0], :, :, -1].min() < 0.75 and cover[order[1], :, :, 0].min() < 0.85
    np.testing.assert_allclose(cover[order[2]], 1.0, atol=1e-6)


def _bake_atlas(tmp_path, name, **kw):
    (tmp_path / name).mkdir()
    path = _stage(tmp_path / name, [(0.0, 1.5)], **kw)
    bake = tmp_path / name / "bake"
    bake_mod.bake(path, "0", bake_dir=bake, out=lambda m: None)
    atlas = next(bake.rglob("*.atlas.exr"))
    ch, _ = imageio.read_exr(atlas)
    return ch


def test_the_bake_holds_the_dome_share_of_the_colour(tmp_path):
    both = _bake_atlas(tmp_path, "both", sun_intensity=3.0)
    dome = _bake_atlas(tmp_path, "dome", sun_intensity=0.0)
    sun = _bake_atlas(tmp_path, "sun", sun_intensity=3.0, sky=(0.0, 0.0, 0.0))
    assert set(imageio.CHANNELS["sky"]) <= set(both)
    for c in "RGB":
        share = both[f"sky.{c}"]
        # the share is the colour of the same tree with the sun off, and the sun's part adds to it
        np.testing.assert_allclose(share, dome[c], rtol=2e-3, atol=2e-4)
        assert np.all(both[c] + 2e-3 >= share)
        assert both[c].sum() > 1.5 * share.sum() > 0
        np.testing.assert_allclose(sun[f"sky.{c}"], 0.0, atol=1e-7)
        np.testing.assert_allclose(dome[f"sky.{c}"], dome[c], rtol=2e-3, atol=2e-4)


def test_a_dome_lit_tree_between_dense_neighbours_is_as_dark_as_the_volume_draws_it(tmp_path):
    """A thin tree between two dense ones on a ground, under a dome and no
    sun, its middle filling the frame: its baked light is the sky it sees
    alone; in the forest its neighbours hide much of it. The volume renderer
    (its defaults, the reference) draws what the forest lets through."""
    from sylva import registry

    path = _stage(tmp_path, [(-2.6, 6.0), (0.0, 0.8), (2.6, 6.0)], eye=(1.0, -12.0, 1.0), res=(40, 40),
                  aperture=6.0, ground=True)
    bake = tmp_path / "bake"
    bake_mod.bake(path, "0", bake_dir=bake, out=lambda m: None)
    vol = registry.load("volume", "delegate").render(scene_index.read_scene(scene_index.open_stage(path), 0.0), {})
    on = shot_mod.Shot(path, bake, mode="blend", say=lambda m: None).render(0.0)[0]
    off = shot_mod.Shot(path, bake, mode="blend", say=lambda m: None,
                        delegate_settings={"sky_cover": "none"}).render(0.0)[0]
    # the middle tree's pixels, where the volume and both impostors see it mostly opaque
    mask = (vol["alpha"] > 0.5) & (on["alpha"] > 0.5)
    assert mask.sum() > 100
    lum = [float((a["color"][mask] @ np.array([0.2126, 0.7152, 0.0722])).mean()) for a in (vol, on, off)]
    # without the cover the impostor is far brighter than the reference; with it, close
    assert lum[2] > 1.04 * lum[0], lum
    assert abs(lum[1] - lum[0]) < 0.4 * abs(lum[2] - lum[0]), lum
