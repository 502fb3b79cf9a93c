"""The impostor delegate: closed forms on hand-made quads, then against the
reference on real trees."""
import numpy as np
import pytest
from pxr import Gf

from sylva import registry
from sylva.io import imageio
from sylva.scene import records
from sylva.tools import metrics
from helpers_stages import stage_with_volumes
from conftest import SAMPLES, run_sylva

impostor = registry.load("impostor", "delegate")
PAPER = {"mode": "paper"}      # these scenes hold emitted billboards: the paper mode draws them


def _camera(eye, target, w=64, h=48, focal=35.0, aperture=36.0):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = (eye - target) / np.linalg.norm(eye - target)
    ref = np.array([0, 0, 1.0]) if abs(back[2]) < 0.99 else np.array([0, 1.0, 0])
    right = np.cross(ref, back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return records.Camera("/Cam", m, focal, aperture, aperture * h / w, 0.0, 0.0, 0.1, 1e4, w, h)


def _scene(camera, billboards=(), cards=(), meshes=(), sun=(0, 0, 1.0), sky=(0, 0, 0)):
    return records.Scene(time=0.0, camera=camera, sun=records.Sun(np.asarray(sun) / np.linalg.norm(sun),
                                                                  np.ones(3)),
                         sky=np.asarray(sky, float), meshes=tuple(meshes), prototypes=(),
                         instances=records.Instances(np.zeros(0, np.int32), np.zeros((0, 4, 4)), ()),
                         billboards=tuple(billboards), shadow_cards=tuple(cards))


def _texture(path, rgb, a, z=None):
    h, w = a.shape
    imageio.write_exr(path, {"color": np.broadcast_to(rgb, (h, w, 3)).astype(np.float32), "alpha": a,
                             "depth": np.zeros((h, w), np.float32) if z is None else z})
    return str(path)


def test_opaque_uniform_billboard_renders_its_colour_and_nothing_else(tmp_path):
    tex = _texture(tmp_path / "t.exr", np.array([0.3, 0.6, 0.2], np.float32), np.ones((8, 8), np.float32))
    quad = records.Quad(0, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0]),
                        np.array([0, 0, 1.0, 1.0]), tex, 1.0)
    out = impostor.render(_scene(_camera((0, -10, 0), (0, 0, 0)), [quad]), PAPER)
    # the quad spans |x|, |z| <= 1 at distance 10: pixels whose centre ray lands inside
    cam = out["color"].shape
    half_w = 10 * 18 / 35                          # half the view width at the quad
    cols = ((np.arange(cam[1]) + 0.5) / cam[1] * 2 - 1) * half_w
    half_h = half_w * cam[0] / cam[1]
    rows = (1 - (np.arange(cam[0]) + 0.5) / cam[0] * 2) * half_h
    inside = (np.abs(rows)[:, None] < 1) & (np.abs(cols)[None, :] < 1)
    assert inside.sum() > 20
    np.testing.assert_allclose(out["color"][inside], np.tile([0.3, 0.6, 0.2], (inside.sum(), 1)), atol=1e-6)
    assert (out["alpha"][inside] == 1).all() and (out["alpha"][~inside] == 0).all()
    assert (out["color"][~inside] == 0).all()


def _bilinear(a, x, y):
    h, w = a.shape
    x = np.clip(x, 0, w - 1)
    y = np.clip(y, 0, h - 1)
    i = np.minimum(x.astype(int), w - 2)
    j = np.minimum(y.astype(int), h - 2)
    fx, fy = x - i, y - j
    return ((a[j, i] * (1 - fx) + a[j, i + 1] * fx) * (1 - fy) + (a[j + 1, i] * (1 - fx) + a[j + 1, i + 1] * fx) * fy)


def test_shadow_card_shadow_is_its_texture_projected_along_the_sun(tmp_path):
    yy, xx = np.mgrid[0:16, 0:16]
    alpha = (0.5 + 0.5 * np.sin(xx / 3.0) * np.cos(yy / 4.0)).astype(np.float32)
    tex = _texture(tmp_path / "shadow.exr", np.zeros(3, np.float32), alpha)
    sun = np.array([0.6, 0.0, 0.8])
    right = np.array([0.0, 1.0, 0.0]) * 2.0
    up = np.cross(sun, right / 2.0) * 2.0            # card perpendicular to the sun
    centre = np.array([0.0, 0.0, 3.0])
    card = records.Quad(0, centre, right, up, sun, np.array([0, 0, 1.0, 1.0]), tex, 1.0)
    g = records.Mesh("/G", np.array([[[-20, -20, 0], [20, -20, 0], [20, 20, 0]],
                                     [[-20, -20, 0], [20, 20, 0], [-20, 20, 0]]], float), np.ones(3))
    cam = records.Camera("/Cam", np.array([[1, 0, 0, -2.25], [0, 1, 0, 0], [0, 0, 1, 30], [0, 0, 0, 1.0]]),
                         50.0, 10.0, 10.0, 0.0, 0.0, 0.1, 1e4, 60, 60)   # straight down over the shadow
    out = impostor.render(_scene(cam, [], [card], [g], sun=sun), PAPER)
    # expected: each ground point's sun ray meets the card at (s, u); Lambert under
    # irradiance 1, albedo 1: lit = ndl / pi * (1 - alpha)
    n = 60
    half = 30 * 5 / 50
    xs = -2.25 + ((np.arange(n) + 0.5) / n * 2 - 1) * half
    ys = (1 - (np.arange(n) + 0.5) / n * 2) * half
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X, Y, np.zeros_like(X)], -1)
    t = ((centre - P) @ sun) / (sun @ sun)
    Q = P + t[..., None] * sun - centre
    s = Q @ right / (right @ right)
    u = Q @ up / (up @ up)
    inside = (np.abs(s) < 0.97) & (np.abs(u) < 0.97)
    a = _bilinear(alpha, (s + 1) / 2 * 16 - 0.5, (1 - u) / 2 * 16 - 0.5)
    lit = 0.8 / np.pi
    expected = np.where(inside, lit * (1 - a), lit)
    border = ~inside & ((np.abs(s) < 1.03) & (np.abs(u) < 1.03))
    assert inside.sum() > 500
    # the renderer reads the card through its deep shadow map (half a card texel
    # a map texel, bilinear): measured here, max 0.0097 and mean 0.0006 of the
    # lit 0.8 (scaled to it here), the largest within a map texel of the card's edge
    err = np.abs(out["color"][..., 0] - expected)[~border] / lit * 0.8
    assert err.mean() < 1e-3 and err.max() < 0.012, (err.mean(), err.max())


def _tree_stage(tmp_path, name, placements, eye, target, res=(96, 96)):
    """A stage of sample trees (by asset) placed by 4x4 matrices, saved to disk."""

    stage = stage_with_volumes(tmp_path, [], eye=eye, target=target, sun=(-0.6, -0.5, 0.6),
                               sky=(0.55, 0.68, 0.88), ground=True, res=res, aperture=24.0, focal=35.0)
    for i, (asset, xf) in enumerate(placements):
        p = stage.DefinePrim(f"/World/T{i}")
        p.GetReferences().AddReference(str(SAMPLES / "assets/trees" / asset / f"{asset}.usda"))
        from pxr import UsdGeom
        UsdGeom.Xformable(p).AddTransformOp().Set(Gf.Matrix4d(np.asarray(xf).T.tolist()))
    stage.GetRootLayer().Export(str(tmp_path / f"{name}.usda"))
    return tmp_path / f"{name}.usda"


def _render_both(tmp_path, stage_path, *extra, impostor=(), reference=()):
    for method in ("impostor", "volume"):
        run_sylva("render", stage_path, "--method", method, "-q", "-o", tmp_path / method / "f.####.exr",
                  *extra, *(impostor if method == "impostor" else reference), check=0)
    read = lambda m: np.stack([imageio.read_exr(tmp_path / m / "f.0000.exr")[0][c] for c in "RGB"], -1)  # noqa
    return read("impostor"), read("volume")


def test_one_tree_at_a_baked_direction_matches_the_reference(tmp_path):
    # camera on the fixed direction azimuth 0, elevation 30 of the tree's centre (0, 0, 5)
    d = 40.0
    eye = (d * np.cos(np.radians(30)), 0.0, 5.0 + d * np.sin(np.radians(30)))
    stage = _tree_stage(tmp_path, "one", [("oak", np.eye(4))], eye, (0, 0, 5.0))
    imp, ref = _render_both(tmp_path, stage, "--frames", "0")
    m = metrics.compare(imp, ref)
    # measured (2026-12-14): mean_abs 0.0043, FLIP 0.017, SSIM 0.993; thresholds at about twice that
    print("one tree at a baked direction", m)
    assert m["mean_abs"] < 0.008 and m["flip"] < 0.035, m


@pytest.mark.parametrize("turn", [0.0, 90.0])
def test_one_tree_under_a_textured_dome_matches_the_reference(tmp_path, turn):
    # a dome whose light varies strongly with direction and colour (pole +Z):
    # the bake sees it in the tree's own frame (turned with the instance), the
    # ground's sky maps carry its colour, the sky behind is the map
    from pxr import Sdf, Usd, UsdLux

    h = 64
    lat = np.pi / 2 - np.pi * np.arange(h) / (h - 1)
    lon = np.pi - 2 * np.pi * np.arange(2 * h) / (2 * h - 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    mx, my, mz = np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)
    wx, wy, wz = mx, -mz, my                            # pole +Z: map (x, y, z) is world (x, -z, y)
    sky = np.stack([0.4 + 0.35 * wx, 0.5 + 0.2 * wz, 0.6 - 0.3 * wy], -1).astype(np.float32)
    imageio.write_exr_pixels(tmp_path / "sky.exr", np.clip(sky, 0.05, None), ("R", "G", "B"))
    c, sn = np.cos(np.radians(turn)), np.sin(np.radians(turn))
    rot = np.array([[c, -sn, 0, 0], [sn, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    d = 40.0
    eye = rot[:3, :3] @ np.array([d * np.cos(np.radians(30)), 0.0, 5.0 + d * np.sin(np.radians(30))])
    path = _tree_stage(tmp_path, "one", [("oak", rot)], tuple(eye), (0, 0, 5.0))
    stage = Usd.Stage.Open(str(path))
    dome = stage.GetPrimAtPath("/Sky")
    dome.SetTypeName("DomeLight_1")
    UsdLux.DomeLight_1(dome).CreateTextureFileAttr(Sdf.AssetPath(str(tmp_path / "sky.exr")))
    UsdLux.DomeLight_1(dome).CreatePoleAxisAttr("Z")
    stage.Save()
    imp, ref = _render_both(tmp_path, path, "--frames", "0")
    m = metrics.compare(imp, ref)
    print("one tree under a textured dome", turn, m)
    assert m["mean_abs"] < 0.008 and m["flip"] < 0.035, m
    # the sky behind (no tree, no ground): the same map in both
    sky_px = ref.sum(-1) > 0
    assert np.abs(imp - ref).max(-1)[sky_px].mean() < 0.01


def test_depth_compositing_beats_billboard_sorting_for_interpenetrating_trees(tmp_path):
    shift = np.eye(4)
    shift[:3, 3] = (2.5, 1.5, 0.0)
    stage = _tree_stage(tmp_path, "two", [("oak", np.eye(4)), ("maple", shift)], (22.0, -26.0, 9.0),
                        (1.2, 0.7, 4.5))
    imp, ref = _render_both(tmp_path, stage, "--frames", "0", impostor=("--impostor-mode", "paper", "--write-emit"))
    # the same emitted frame, composited by whole billboards instead of texel depth
    from sylva.jobs import emit as emit_mod
    from sylva.scene import scene_index
    st = emit_mod.open_with_bake(stage, tmp_path / "impostor" / "bake")
    st.GetSessionLayer().subLayerPaths.insert(0, str(tmp_path / "impostor" / "emit" / "two.emit.usda"))
    scene = scene_index.read_scene(st, 0)
    plain = impostor.render(scene, {**PAPER, "depth_sort": False})["color"]
    depth_err, plain_err = metrics.compare(imp, ref), metrics.compare(plain, ref)
    # measured (2026-12-14): mean_abs 0.0106 vs 0.0111, FLIP 0.045 vs 0.048
    print("depth-composited", depth_err, "billboard-sorted", plain_err)
    assert depth_err["mean_abs"] < plain_err["mean_abs"], (depth_err, plain_err)
    assert depth_err["flip"] < plain_err["flip"], (depth_err, plain_err)


def _pixel_rays(cam):
    """World ray directions through the pixel centres of a records.Camera (perspective)."""
    h, w = cam.height, cam.width
    x = ((np.arange(w) + 0.5) / w * 2 - 1) * cam.h_aperture / 2 / cam.focal_length
    y = (1 - (np.arange(h) + 0.5) / h * 2) * cam.v_aperture / 2 / cam.focal_length
    X, Y = np.meshgrid(x, y)
    d = np.stack([X, Y, -np.ones_like(X)], -1) @ cam.to_world[:3, :3].T
    return cam.to_world[:3, 3], d


def _hits(eye, d, centre, half):
    """Where each ray meets the plane y = centre[1] inside |x|, |z| < half (a facing quad)."""
    t = (centre[1] - eye[1]) / d[..., 1]
    P = eye + t[..., None] * d
    return (np.abs(P[..., 0] - centre[0]) < half) & (np.abs(P[..., 2] - centre[2]) < half)


@pytest.mark.parametrize("front", ["small", "large"])
def test_two_overlapping_semi_transparent_billboards_composite_by_the_closed_form(tmp_path, front):
    # premultiplied colours: over = c_front + (1 - a_front) c_back, alpha a_f + (1 - a_f) a_b
    small = (np.array([0.9, 0.2, 0.1]) * 0.6, 0.6, 1.0)          # colour, opacity, half size
    large = (np.array([0.1, 0.3, 0.8]) * 0.5, 0.5, 2.5)
    cam = _camera((0, -10, 0), (0, 0, 0))
    quads, placed = [], {}
    for k, (name, (rgb, a, half)) in enumerate((("small", small), ("large", large))):
        y = 0.0 if name == front else 3.0
        tex = _texture(tmp_path / f"{name}.exr", rgb.astype(np.float32), np.full((8, 8), a, np.float32))
        quads.append(records.Quad(k, np.array([0.0, y, 0.0]), np.array([half, 0, 0]), np.array([0, 0, half]),
                                  np.array([0, -1.0, 0]), np.array([0, 0, 1.0, 1.0]), tex, 1.0))
        placed[name] = (np.array([0.0, y, 0.0]), half)
    out = impostor.render(_scene(cam, quads), PAPER)
    eye, d = _pixel_rays(cam)
    inner = {n: _hits(eye, d, c, h - 0.05) for n, (c, h) in placed.items()}
    outer = {n: _hits(eye, d, c, h + 0.05) for n, (c, h) in placed.items()}
    back = "large" if front == "small" else "small"
    f, b = dict(small=small, large=large)[front], dict(small=small, large=large)[back]
    both = inner["small"] & inner["large"]
    only_large = inner["large"] & ~outer["small"]
    assert both.sum() > 30 and only_large.sum() > 30
    np.testing.assert_allclose(out["color"][both], np.tile(f[0] + (1 - f[1]) * b[0], (both.sum(), 1)), atol=1e-5)
    np.testing.assert_allclose(out["alpha"][both], f[1] + (1 - f[1]) * b[1], atol=1e-5)
    np.testing.assert_allclose(out["color"][only_large], np.tile(large[0], (only_large.sum(), 1)), atol=1e-5)
    assert (out["alpha"][~(outer["small"] | outer["large"])] == 0).all()


def test_another_trees_shadow_card_darkens_a_billboard_texel_by_its_opacity(tmp_path):
    # a lit billboard (instance 0) and, between it and the sun, the shadow card
    # of another tree (instance 1, opacity 0.7): the texels it shadows keep 0.3
    # of their colour, the rest all of it; a card of the billboard's own tree
    # casts nothing on it (its own shadow is in the bake)
    rgb = np.array([0.5, 0.4, 0.3], np.float32)
    bb_tex = _texture(tmp_path / "bb.exr", rgb, np.ones((8, 8), np.float32))
    billboard = records.Quad(0, np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 0, 2.0]), np.array([0, -1.0, 0]),
                             np.array([0, 0, 1.0, 1.0]), bb_tex, 1.0)
    sun = np.array([0.0, -1.0, 1.0]) / np.sqrt(2)
    card_tex = _texture(tmp_path / "card.exr", np.zeros(3, np.float32), np.full((8, 8), 0.7, np.float32))
    c_centre = np.array([0.5, 0.0, 0.3]) + 3.0 * sun
    c_right = np.array([0.6, 0.0, 0.0])
    c_up = np.cross(sun, c_right / 0.6) * 0.6
    results = {}
    for owner in (1, 0):
        card = records.Quad(owner, c_centre, c_right, c_up, sun, np.array([0, 0, 1.0, 1.0]), card_tex, 1.0)
        cam = _camera((0, -10, 0), (0, 0, 0), w=96, h=96, aperture=20.0)
        results[owner] = impostor.render(_scene(cam, [billboard], [card], sun=sun), PAPER)["color"]
    eye, d = _pixel_rays(cam)
    t = -eye[1] / d[..., 1]
    P = eye + t[..., None] * d                                   # on the billboard's plane y = 0
    on_bb = (np.abs(P[..., 0]) < 1.9) & (np.abs(P[..., 2]) < 1.9)
    s = ((P - c_centre) @ c_right) / (c_right @ c_right)       # where P's sun ray crosses the card
    u = ((P - c_centre) @ c_up) / (c_up @ c_up)
    core, rim = (np.abs(s) < 0.9) & (np.abs(u) < 0.9), (np.abs(s) < 1.1) & (np.abs(u) < 1.1)
    lit, shade = on_bb & ~rim, on_bb & core
    assert shade.sum() > 40 and lit.sum() > 200
    np.testing.assert_allclose(results[1][shade], np.tile(rgb * 0.3, (shade.sum(), 1)), atol=2e-3)
    np.testing.assert_allclose(results[1][lit], np.tile(rgb, (lit.sum(), 1)), atol=2e-3)
    np.testing.assert_allclose(results[0][on_bb], np.tile(rgb, (on_bb.sum(), 1)), atol=1e-6)
