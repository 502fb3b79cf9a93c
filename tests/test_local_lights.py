"""UsdLux's Sphere, Rect, Disk and Cylinder lights in the volume method, against
closed forms: a ground lit by a sphere light (E = pi L (r/d)^2 cos), by a rect
light parallel to it (the form factor of a rectangle to a point, summed over
the four corner rectangles), and a tree that shadows it; on a tree, light adds
(the frame with a sun and a sphere light is the sum of each alone). The pixel's
ground point comes from the camera's own USD values here, not the renderer.
The impostors' approximation (scene/local_lights.ImpostorLights) against the
same closed form on the ground and against the volume on an optically thin
tree, where it is exact but for the texel's one depth."""
import math

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from helpers_stages import box_asset, layer_over, stage_with_volumes
from test_dome_texture import _latlong, _texture
from sylva.io import imageio
from sylva.scene import authoring
from sylva.tools import metrics
from conftest import SAMPLES, run_sylva

RES = 24
EYE_Z = 6.0
FOCAL, APERTURE = 20.0, 36.0


def _ground_stage(tmp_path, add_light, tree_at=(-40.0, 0.0, 0.0), value=1.0):
    """A white ground seen straight down from EYE_Z, no sun or sky; one box tree
    (far off unless tree_at says); add_light(stage) puts the light in."""
    box, dims = box_asset(tmp_path, value=value)
    xf = Gf.Matrix4d(1.0).SetTranslateOnly(Gf.Vec3d(*tree_at))
    stage = stage_with_volumes(tmp_path, [(box, dims, xf)], eye=(0.0, 0.0, EYE_Z), target=(0.0, 0.0, 0.0),
                               sun_intensity=0.0, ground=True, res=(RES, RES), focal=FOCAL, aperture=APERTURE)
    add_light(stage)
    path = tmp_path / "lit.usda"
    stage.GetRootLayer().Export(str(path))
    return path


def _ground_points(path):
    """World point of the ground (z = 0) under each pixel's centre, from the stage's camera."""
    stage = Usd.Stage.Open(str(path))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cam"))
    m = np.array(UsdGeom.Xformable(cam).ComputeLocalToWorldTransform(0), np.float64).T
    h_ap, v_ap = cam.GetHorizontalApertureAttr().Get(), cam.GetVerticalApertureAttr().Get()
    f = cam.GetFocalLengthAttr().Get()
    u = ((np.arange(RES) + 0.5) / RES - 0.5) * h_ap / f
    v = (0.5 - (np.arange(RES) + 0.5) / RES) * v_ap / f
    x, y = np.meshgrid(u, v)                       # rows top to bottom
    d = np.stack([x, y, -np.ones_like(x)], -1) @ m[:3, :3].T
    eye = m[:3, 3]
    t = -eye[2] / d[..., 2]
    return eye + t[..., None] * d


def _render(path, tmp_path, name, *extra, method="volume"):
    out = tmp_path / name / "f.####.exr"
    if method != "volume":
        extra = (*extra, "--bake-dir", tmp_path / f"{name}-bake")
    proc = run_sylva("render", path, "--method", method, "--frames", "0", "-q", *extra, "-o", out, check=0)
    ch, attrs = imageio.read_exr(tmp_path / name / "f.0000.exr")
    return np.stack([ch[c] for c in "RGB"], -1), attrs, proc


def _at(stage, path, typ, translate):
    light = typ.Define(stage, path)
    light.AddTranslateOp().Set(Gf.Vec3d(*translate))
    return light


def test_a_sphere_light_lights_the_ground_as_the_closed_form(tmp_path):
    h, r, L = 2.0, 0.3, 40.0

    def add(stage):
        light = _at(stage, "/Lights/Bulb", UsdLux.SphereLight, (0.5, 0.0, h))
        light.CreateRadiusAttr(r)
        light.CreateIntensityAttr(L)

    path = _ground_stage(tmp_path, add)
    rgb, _, proc = _render(path, tmp_path, "sphere")
    assert "note" not in proc.stderr, proc.stderr
    p = _ground_points(path)
    d = np.linalg.norm(p - np.array([0.5, 0.0, h]), axis=-1)
    want = (1.0 / math.pi) * math.pi * L * (r / d) ** 2 * (h / d)       # albedo / pi * E
    np.testing.assert_allclose(rgb[..., 1], want, rtol=2e-3)

    def add_normalized(stage):      # normalize: the power of L over the area, whatever the radius
        add(stage)
        light = UsdLux.SphereLight(stage.GetPrimAtPath("/Lights/Bulb"))
        light.GetRadiusAttr().Set(2 * r)
        light.CreateNormalizeAttr(True)

    (tmp_path / "n").mkdir()
    rgb, _, _ = _render(_ground_stage(tmp_path / "n", add_normalized), tmp_path, "sphere-normalized")
    np.testing.assert_allclose(rgb[..., 1], want / (4 * math.pi * r * r), rtol=2e-3)


def _corner(X, Y):
    """Form factor from a point to the rectangle [0, X] x [0, Y] above it at height 1 (signed in X and Y)."""
    a, b = np.sqrt(1 + X * X), np.sqrt(1 + Y * Y)
    return (X / a * np.arctan(Y / a) + Y / b * np.arctan(X / b)) / (2 * math.pi)


def test_a_rect_light_lights_the_ground_as_the_form_factor(tmp_path):
    h, w, ht, L = 2.0, 3.0, 1.5, 5.0        # a 3 x 1.5 panel 2 above the ground, facing down (UsdLux's -Z)

    def add(stage):
        light = _at(stage, "/Lights/Panel", UsdLux.RectLight, (0.0, 0.0, h))
        light.CreateWidthAttr(w)
        light.CreateHeightAttr(ht)
        light.CreateIntensityAttr(L)
        light.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))

    path = _ground_stage(tmp_path, add)
    rgb, _, proc = _render(path, tmp_path, "rect")
    assert "note" not in proc.stderr, proc.stderr
    p = _ground_points(path)
    x1, x2 = (-w / 2 - p[..., 0]) / h, (w / 2 - p[..., 0]) / h
    y1, y2 = (-ht / 2 - p[..., 1]) / h, (ht / 2 - p[..., 1]) / h
    F = _corner(x2, y2) - _corner(x1, y2) - _corner(x2, y1) + _corner(x1, y1)
    want = L * F                               # albedo / pi * pi L F
    for c, tint in enumerate((1.0, 0.5, 0.25)):
        np.testing.assert_allclose(rgb[..., c], tint * want, rtol=0.02)
    # the impostors light the surfaces with the same patches (no tree in view to shadow them;
    # no sun or dome baked, so not the trees, which they say)
    rgb, _, proc = _render(path, tmp_path, "rect-impostor", method="impostor")
    assert "note: RectLight /Lights/Panel lights the surfaces only in the impostors" in proc.stderr, proc.stderr
    for c, tint in enumerate((1.0, 0.5, 0.25)):
        np.testing.assert_allclose(rgb[..., c], tint * want, rtol=0.02)

    def flipped(stage):         # turned over (emitting up, away from the ground): dark
        add(stage)
        UsdGeom.Xformable(stage.GetPrimAtPath("/Lights/Panel")).AddRotateXOp().Set(180.0)
    (tmp_path / "f").mkdir()
    rgb, _, _ = _render(_ground_stage(tmp_path / "f", flipped), tmp_path, "rect-up")
    assert rgb.max() == 0.0


def _panel_form_factor(path, h, w, ht):
    p = _ground_points(path)
    x1, x2 = (-w / 2 - p[..., 0]) / h, (w / 2 - p[..., 0]) / h
    y1, y2 = (-ht / 2 - p[..., 1]) / h, (ht / 2 - p[..., 1]) / h
    return _corner(x2, y2) - _corner(x1, y2) - _corner(x2, y1) + _corner(x1, y1)


def test_a_mesh_light_lights_the_ground_as_the_form_factor_from_its_front_faces(tmp_path):
    """A Mesh with MeshLightAPI: a 3 x 1.5 panel of two faces (a quad and its
    triangulation are the same surface) 2 above the ground. Facing down it
    gives the rectangle's form factor; wound the other way it faces up and
    the ground is dark, unless doubleSided; normalized, the power is the same
    whatever the panel's size; the mesh itself is not drawn (the ground
    under it is lit, as the form factor says)."""
    h, w, ht, L = 2.0, 3.0, 1.5, 5.0
    corners = [(-w / 2, -ht / 2, h), (w / 2, -ht / 2, h), (w / 2, ht / 2, h), (-w / 2, ht / 2, h)]

    def panel(faces, counts, double=False, normalize=False, intensity=L):
        def add(stage):
            mesh = UsdGeom.Mesh.Define(stage, "/Lights/Panel")
            mesh.CreatePointsAttr([Gf.Vec3f(*c) for c in corners])
            mesh.CreateFaceVertexCountsAttr(counts)
            mesh.CreateFaceVertexIndicesAttr(faces)
            mesh.CreateDoubleSidedAttr(double)
            UsdLux.MeshLightAPI.Apply(mesh.GetPrim())
            light = UsdLux.LightAPI(mesh.GetPrim())
            light.CreateIntensityAttr(intensity)
            light.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
            light.CreateNormalizeAttr(normalize)
        return add

    down_quad = panel([0, 3, 2, 1], [4])                       # clockwise seen from above: the front faces -Z
    down_tris = panel([0, 3, 2, 0, 2, 1], [3, 3])
    up = panel([0, 1, 2, 3], [4])
    cases = {"quad": down_quad, "tris": down_tris, "up": up, "up-double": panel([0, 1, 2, 3], [4], double=True),
             "normalized": panel([0, 3, 2, 1], [4], normalize=True, intensity=L * w * ht)}
    images = {}
    for name, add in cases.items():
        (tmp_path / name).mkdir()
        path = _ground_stage(tmp_path / name, add)
        images[name], _, proc = _render(path, tmp_path, f"r-{name}")
        assert "note" not in proc.stderr, proc.stderr
    want = L * _panel_form_factor(path, h, w, ht)
    for name in ("quad", "tris", "up-double", "normalized"):
        for c, tint in enumerate((1.0, 0.5, 0.25)):
            np.testing.assert_allclose(images[name][..., c], tint * want, rtol=0.02, err_msg=name)
    assert images["up"].max() == 0.0

    def glowing(stage):         # a bound material's glow would tint the light (its default sync mode): a note
        down_quad(stage)
        from pxr import UsdShade
        material = UsdShade.Material.Define(stage, "/Looks/Glow")
        UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/Lights/Panel")).Bind(material)
    (tmp_path / "g").mkdir()
    rgb, _, proc = _render(_ground_stage(tmp_path / "g", glowing), tmp_path, "glow")
    assert "/Lights/Panel.light:materialSyncMode" in proc.stderr and "is not rendered" in proc.stderr
    np.testing.assert_array_equal(rgb, images["quad"])


def test_disk_and_cylinder_lights_give_their_power(tmp_path):
    """Far from the light (20 of its sizes away, straight below), a disk facing
    down is a point of intensity L pi r^2 along its axis, and a cylinder seen
    side on one of L 2 r length."""
    h, r, length, L = 4.0, 0.1, 0.2, 100.0
    cases = {"disk": (UsdLux.DiskLight, math.pi * r * r), "cylinder": (UsdLux.CylinderLight, 2 * r * length)}
    for name, (typ, projected) in cases.items():
        def add(stage, typ=typ):
            light = _at(stage, "/Lights/L", typ, (0.0, 0.0, h))
            light.CreateRadiusAttr(r)
            light.CreateIntensityAttr(L)
            if typ is UsdLux.CylinderLight:
                light.CreateLengthAttr(length)
        (tmp_path / name).mkdir()
        path = _ground_stage(tmp_path / name, add)
        rgb, _, _ = _render(path, tmp_path, name)
        p = _ground_points(path)
        d = np.linalg.norm(p - np.array([0.0, 0.0, h]), axis=-1)
        centre = d.argmin()
        want = L * projected / d.ravel()[centre] ** 2 / math.pi       # albedo / pi * I / d^2
        assert rgb[..., 0].ravel()[centre] == pytest.approx(want, rel=0.01), name


def _crosses(a, b, lo, hi):
    """Whether the segments a -> b (arrays of points) pass through the box [lo, hi] (slab test)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - a) / d, (hi - a) / d
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    return (near < far) & (far > 0) & (near < 1)


def test_a_tree_between_the_light_and_the_ground_shadows_it(tmp_path):
    """A dense slab (optical depth 25 through it) between a sphere light and the
    ground: the ground whose segment to the light crosses the slab is dark, the
    rest is lit as with no slab (the closed form), as the geometry here says."""
    light = np.array([0.0, 0.0, 5.0])

    def add(stage):
        _at(stage, "/Lights/Bulb", UsdLux.SphereLight, tuple(light)).CreateIntensityAttr(30.0)
        UsdLux.SphereLight(stage.GetPrimAtPath("/Lights/Bulb")).CreateRadiusAttr(0.1)

    slab = np.full((9, 9, 2), 100.0, np.float32)
    box, dims = box_asset(tmp_path, density=slab)
    xf = Gf.Matrix4d(1.0).SetTranslateOnly(Gf.Vec3d(-1.0, -1.0, 3.0))
    stage = stage_with_volumes(tmp_path, [(box, dims, xf)], eye=(0.0, 0.0, EYE_Z), target=(0.0, 0.0, 0.0),
                               sun_intensity=0.0, ground=True, res=(RES, RES), focal=FOCAL, aperture=APERTURE)
    add(stage)
    path = tmp_path / "slab.usda"
    stage.GetRootLayer().Export(str(path))
    rgb = _render(path, tmp_path, "slab")[0][..., 0]
    p = _ground_points(path)
    lo, hi = np.array([-1.0, -1.0, 3.0]), np.array([1.0, 1.0, 3.25])
    seen = ~_crosses(p, np.broadcast_to([0.0, 0.0, EYE_Z], p.shape), lo - 0.05, hi + 0.05)
    shadowed = _crosses(p, np.broadcast_to(light, p.shape), lo + 0.05, hi - 0.05) & seen
    open_ = ~_crosses(p, np.broadcast_to(light, p.shape), lo - 0.05, hi + 0.05) & seen
    assert shadowed.sum() >= 8 and open_.sum() >= 100, (shadowed.sum(), open_.sum())
    d = np.linalg.norm(p - light, axis=-1)
    want = 30.0 * (0.1 / d) ** 2 * (light[2] / d)
    np.testing.assert_allclose(rgb[open_], want[open_], rtol=2e-3)
    assert rgb[shadowed].max() < 0.01 * want[shadowed].min()


def test_on_a_tree_a_sphere_light_adds_to_the_sun_and_the_impostors_approximate_it(tmp_path):
    def bulb(intensity, sun=True):
        def edit(stage):
            light = UsdLux.SphereLight.Define(stage, "/Rig/Bulb")
            light.AddTranslateOp().Set(Gf.Vec3d(2.0, -2.0, 3.0))
            light.CreateRadiusAttr(0.25)
            light.CreateIntensityAttr(intensity)
            if not sun:
                UsdLux.DistantLight(stage.GetPrimAtPath("/Lights/Sun")).GetIntensityAttr().Set(0.0)
                for p in stage.Traverse():
                    if p.IsA(UsdLux.DomeLight):
                        UsdGeom.Imageable(p).MakeInvisible()
        return edit

    args = ("--res", "32", "32", "--frames", "1")
    both = layer_over(SAMPLES / "single_tree.usda", tmp_path / "both.usda", bulb(2000.0))
    sun = layer_over(SAMPLES / "single_tree.usda", tmp_path / "sun.usda", bulb(0.0))
    alone = layer_over(SAMPLES / "single_tree.usda", tmp_path / "alone.usda", bulb(2000.0, sun=False))
    frames = {}
    for name, path in (("both", both), ("sun", sun), ("alone", alone)):
        run_sylva("render", path, "--method", "volume", *args, "-q", "-o", tmp_path / name / "f.####.exr", check=0)
        ch, _ = imageio.read_exr(tmp_path / name / "f.0001.exr")
        frames[name] = np.stack([ch[c] for c in "RGB"], -1)
    assert frames["alone"].mean() > 0.05 * frames["sun"].mean()
    np.testing.assert_allclose(frames["both"], frames["sun"] + frames["alone"], rtol=1e-4,
                               atol=1e-5 * float(frames["both"].max()))
    # the impostors approximate the bulb (its light on the tree from the baked dome share): nearer
    # the volume's frame than without it, and they say how
    imp = {}
    for name, path in (("both", both), ("sun", sun)):
        proc = run_sylva("render", path, "--method", "impostor", *args, "-o", tmp_path / f"imp_{name}" / "f.####.exr",
                         "--bake-dir", tmp_path / "bake", check=0)
        ch, _ = imageio.read_exr(tmp_path / f"imp_{name}" / "f.0001.exr")
        imp[name] = np.stack([ch[c] for c in "RGB"], -1)
        if name == "both":
            assert "note: SphereLight /Rig/Bulb is approximated by the impostors: on the trees from their baked " \
                   "dome share" in proc.stderr, proc.stderr
    with_bulb, without = metrics.flip(frames["both"], imp["both"]), metrics.flip(frames["both"], imp["sun"])
    assert with_bulb < 0.6 * without, (with_bulb, without)
    proc = run_sylva("render", both, "--method", "impostor", "--impostor-mode", "paper", *args,
                     "-o", tmp_path / "paper" / "f.####.exr", "--bake-dir", tmp_path / "bake", check=0)
    assert "note: SphereLight /Rig/Bulb lights the surfaces only in the impostors' paper mode" in proc.stderr, \
        proc.stderr


def _thin_box_frames(tmp_path, light: str, value: float, bulb_kind: str = "sphere"):
    """A box tree seen from the side against the sky over a ground, lit by a
    sphere light (or a rect light facing the tree, of about the same power)
    and either a dome alone or a sun alone: the bulb's share of each method's
    frame (the frame with it less the frame without), the volume's opacity and
    its sky."""
    box, dims = box_asset(tmp_path, value=value)
    sky = {"dome": (0.6, 0.6, 0.6), "textured dome": (1, 1, 1)}.get(light, (0, 0, 0))
    frames = {}
    for on in (True, False):
        stage = stage_with_volumes(tmp_path, [(box, dims, None)], eye=(1.0, -4.0, 1.2), target=(1.0, 1.0, 1.2),
                                   sun=(-0.4, -0.5, 1.0), sun_intensity=2.0 if light == "sun" else 0.0, sky=sky,
                                   ground=True, res=(48, 48), focal=30.0, aperture=36.0)
        if light == "textured dome":      # brighter overhead than at the horizon, dim below (the ground's side)
            sky_map = _latlong(tmp_path, lambda x, y, z: (0.3 + 0.9 * np.maximum(y, 0), 0.2 + 0.6 * np.maximum(y, 0),
                                                          0.3 + 0.1 * y), h=32)
            _texture(stage, sky_map, pole="Z")
        if bulb_kind == "sphere":
            bulb = _at(stage, "/Bulb", UsdLux.SphereLight, (5.0, -2.0, 3.5))
            bulb.CreateRadiusAttr(0.2)
            bulb.CreateIntensityAttr(3000.0 if on else 0.0)
        else:       # a 1.5 x 1 panel at the same place, its emitting -Z towards the box's centre
            bulb = UsdLux.RectLight.Define(stage, "/Bulb")
            bulb.AddTransformOp().Set(authoring.look_at((5.0, -2.0, 3.5), (1.0, 1.0, 1.0)))
            bulb.CreateWidthAttr(1.5)
            bulb.CreateHeightAttr(1.0)
            bulb.CreateIntensityAttr(250.0 if on else 0.0)
        path = tmp_path / f"{light}_{on}.usda"
        stage.GetRootLayer().Export(str(path))
        for method in ("volume", "impostor"):
            out = tmp_path / f"{light}_{on}_{method}"
            run_sylva("render", path, "--method", method, "--frames", "0", "-q", "-o", out / "f.####.exr",
                      "--bake-dir", tmp_path / f"bake_{light}", check=0)
            ch, _ = imageio.read_exr(out / "f.0000.exr")
            frames[on, method] = (np.stack([ch[c] for c in "RGB"], -1), ch["A"])
    share = {m: frames[True, m][0] - frames[False, m][0] for m in ("volume", "impostor")}
    return share, frames[False, "volume"]


@pytest.mark.parametrize("light, bulb", [("dome", "sphere"), ("sun", "sphere"), ("textured dome", "sphere"),
                                         ("dome", "rect")])
def test_the_impostors_light_a_thin_tree_from_its_baked_light_as_the_volume_does(tmp_path, light, bulb):
    # optically thin (opacity under 0.1): every voxel sees the whole upper dome and the sun
    # unshadowed, so the texel's dome share over 2 pi L_up (L_up the dome's mean over the upper
    # hemisphere, not the whole sphere's; or its sun part over E_sun) times
    # the bulb's irradiance is the bulb's in-scattered light (isotropic phase), up to the
    # texel standing at one depth for the whole ray's 1/d^2 (and, for the rect, its 64 patches
    # taken as one at their centre on the trees, not on the ground)
    share, (_, alpha) = _thin_box_frames(tmp_path, light, 0.05, bulb)
    above = np.arange(48)[:, None] < 24                       # the eye's height: the horizon
    seen = above & (alpha > 0.0)          # above the horizon only the tree is opaque at all
    tree = seen & (alpha > 0.5 * alpha[seen].max())
    assert alpha[tree].max() < 0.1 and tree.sum() >= 60, (alpha[tree].max(), tree.sum())
    for c in range(3):
        v, i = share["volume"][tree][:, c], share["impostor"][tree][:, c]
        assert v.min() > 0.0
        assert 0.9 < i.mean() / v.mean() < 1.05, (c, i.mean() / v.mean())
        assert 0.9 < np.median(i / v) < 1.05, (c, np.median(i / v))
    # the ground below: the bulb's patches as the reference's, unshadowed by the (thin) tree
    ground = ~above[:, 0]
    np.testing.assert_allclose(share["impostor"][ground].mean(), share["volume"][ground].mean(), rtol=0.02)


def test_a_bad_light_size_is_named(tmp_path):
    def add(stage):
        _at(stage, "/Lights/Panel", UsdLux.RectLight, (0.0, 0.0, 2.0)).CreateWidthAttr(-1.0)

    path = _ground_stage(tmp_path, add)
    proc = run_sylva("render", path, "--method", "volume", "--frames", "0", "-o", tmp_path / "o" / "f.####.exr")
    assert proc.returncode == 2 and "/Lights/Panel.inputs:width" in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())
