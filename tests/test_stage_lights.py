"""A studio's lights as Sylva reads them: several DistantLights (one light of
their summed irradiance where they share a direction; the brightest direction
the key sun, the others rendered beside it by the volume method and named by
the impostors, which leave them out), several DomeLights (constant ones
summed), and the lights a method does not render named in a note and the EXR
header, never silence. Checked against the single light they add up to, the
frames of each light alone, and UsdLux's own definition of the irradiance."""
import dataclasses
import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from sylva.io import imageio
from sylva.scene import scene_index
from conftest import SAMPLES, run_sylva
from helpers_stages import layer_over
from test_deep import _flatten, _read_deep

SUN = "/Lights/Sun"


def _over(tmp_path, name, edit, base="single_tree.usda"):
    """A layer over a sample stage, edited by edit(stage)."""
    return layer_over(SAMPLES / base, tmp_path / name, edit)


def _copy_sun(stage, path, intensity=None, rotate=None):
    """A DistantLight like the sample's sun (same transform and attributes), at path."""
    sun = stage.GetPrimAtPath(SUN)
    light = UsdLux.DistantLight.Define(stage, path)
    for attr in sun.GetAttributes():
        if attr.HasAuthoredValue():
            light.GetPrim().CreateAttribute(attr.GetName(), attr.GetTypeName()).Set(attr.Get())
    if intensity is not None:
        light.GetIntensityAttr().Set(intensity)
    if rotate is not None:         # turned about world X by its parent (a prim of its own)
        UsdGeom.Xform.Define(stage, path.rsplit("/", 1)[0]).AddRotateXOp().Set(rotate)
    return light


def _read(path, time=1):
    return scene_index.read_scene(Usd.Stage.Open(str(path)), time)


def test_two_coincident_suns_of_half_intensity_are_the_one_sun(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")
    stage0 = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    intensity = UsdLux.DistantLight(stage0.GetPrimAtPath(SUN)).GetIntensityAttr().Get()

    def edit(stage):
        UsdLux.DistantLight(stage.GetPrimAtPath(SUN)).GetIntensityAttr().Set(intensity / 2)
        _copy_sun(stage, "/Lights/Sun2", intensity / 2)

    two = _read(_over(tmp_path, "two.usda", edit))
    np.testing.assert_allclose(two.sun.irradiance, one.sun.irradiance, rtol=1e-12)
    np.testing.assert_allclose(two.sun.direction, one.sun.direction, atol=1e-12)
    assert any("share one direction" in n and "/Lights/Sun2" in n for n in two.notes)


def test_the_brightest_direction_is_the_key_sun_and_the_other_follows(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")
    stage0 = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    intensity = UsdLux.DistantLight(stage0.GetPrimAtPath(SUN)).GetIntensityAttr().Get()

    def edit(stage):      # the stage's own sun becomes a fill (a third); the key is a new light, turned 60 degrees
        UsdLux.DistantLight(stage.GetPrimAtPath(SUN)).GetIntensityAttr().Set(intensity / 3)
        _copy_sun(stage, "/Key/Light", intensity, rotate=60.0)

    scene = _read(_over(tmp_path, "key.usda", edit))
    c, s_ = np.cos(np.radians(60.0)), np.sin(np.radians(60.0))
    turned = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]]) @ one.sun.direction
    np.testing.assert_allclose(scene.sun.direction, turned, atol=1e-9)
    np.testing.assert_allclose(scene.sun.irradiance, one.sun.irradiance, rtol=1e-12)
    assert scene.sun.paths == ("/Key/Light",) and len(scene.other_suns) == 1
    fill = scene.other_suns[0]
    assert fill.paths == (SUN,)
    np.testing.assert_allclose(fill.direction, one.sun.direction, atol=1e-12)
    np.testing.assert_allclose(fill.irradiance, one.sun.irradiance / 3, rtol=1e-6)
    assert not [n for n in scene.notes if SUN in n or "not rendered" in n]     # read as authored: nothing to say


def test_a_zero_intensity_extra_light_changes_nothing_and_says_nothing(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")
    scene = _read(_over(tmp_path, "zero.usda", lambda st: _copy_sun(st, "/Off/Light", 0.0, rotate=45.0)))
    np.testing.assert_array_equal(scene.sun.irradiance, one.sun.irradiance)
    assert scene.notes == one.notes


def test_constant_domes_sum_and_other_light_kinds_are_said(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")
    assert np.any(one.sky > 0)

    def edit(stage):
        extra = UsdLux.DomeLight.Define(stage, "/Lights/Bounce")
        extra.CreateIntensityAttr(0.25)
        extra.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
        glow = UsdGeom.Mesh.Define(stage, "/Lights/Glow")        # a mesh light without faces: emits nothing
        UsdLux.MeshLightAPI.Apply(glow.GetPrim())
        UsdLux.LightAPI(glow.GetPrim()).CreateIntensityAttr(50.0)
        plugin = UsdLux.PluginLight.Define(stage, "/Lights/Studio")    # a renderer's own light: not rendered
        UsdLux.LightAPI(plugin.GetPrim()).CreateIntensityAttr(50.0)
        UsdLux.RectLight.Define(stage, "/Lights/Card").CreateIntensityAttr(0.0)     # off: nothing said
        UsdLux.SphereLight.Define(stage, "/Lights/Bulb").CreateIntensityAttr(50.0)   # rendered: nothing said

    scene = _read(_over(tmp_path, "domes.usda", edit))
    np.testing.assert_allclose(scene.sky, np.asarray(one.sky) + 0.25 * np.array([1.0, 0.5, 0.25]), rtol=1e-6)
    said = [n for n in scene.notes if n not in one.notes]
    assert len(said) == 2, said
    assert "mesh light /Lights/Glow has no faces: it emits nothing" in said
    assert any("PluginLight /Lights/Studio is not rendered" in n and "Mesh lights" in n for n in said), said
    assert sorted(light.path for light in scene.local_lights) == ["/Lights/Bulb", "/Lights/Glow"]


def test_an_invisible_light_emits_nothing(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")

    def edit(stage):
        _copy_sun(stage, "/Lights/Sun2")
        UsdGeom.Imageable(stage.GetPrimAtPath("/Lights/Sun2")).MakeInvisible()

    scene = _read(_over(tmp_path, "hidden.usda", edit))
    np.testing.assert_array_equal(scene.sun.irradiance, one.sun.irradiance)


def _header_notes(path):
    spec = oiio.ImageInput.open(str(path))
    notes = spec.spec().getattribute("sylva:notes")
    spec.close()
    return notes if isinstance(notes, str) or notes is None else json.dumps(notes)


def test_impostors_from_an_emitted_stage_say_which_light_they_leave_out_and_the_header_keeps_it(tmp_path):
    """A frame rendered from emitted prims (a stage that sublayers `sylva
    emit`'s layers) has the key sun's shadow cards only: the fill is said,
    in the note and the EXR header, never dropped silently."""
    stage0 = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    intensity = UsdLux.DistantLight(stage0.GetPrimAtPath(SUN)).GetIntensityAttr().Get()
    path = _over(tmp_path, "fill.usda", lambda st: _copy_sun(st, "/Fill/Light", intensity / 3, rotate=60.0))
    scene = scene_index.read_scene(Usd.Stage.Open(str(path)), 1)
    from sylva.plugins.impostor import unrendered_lights

    said = [n for n in unrendered_lights(scene) if "DistantLight /Fill/Light (" in n]
    assert len(said) == 1 and "not rendered by the impostors" in said[0] and "33%" in said[0], said
    passes = dataclasses.replace(scene, sun_passes=(scene,))      # a pass for the fill: nothing left to say
    assert not [n for n in unrendered_lights(passes) if "/Fill/Light" in n]


def _rgb(path):
    ch, _ = imageio.read_exr(path)
    return np.stack([ch[c] for c in "RGB"], -1), ch["A"]


def _rig(key=True, fill=True, sky=True):
    """The sample tree under a key (the sample's sun), a warm fill from 70
    degrees away at a quarter of its irradiance (exposure, not intensity) and
    the dome: each light on or off (intensity 0, or the dome invisible)."""
    stage0 = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    intensity = UsdLux.DistantLight(stage0.GetPrimAtPath(SUN)).GetIntensityAttr().Get()
    dome = next(p for p in stage0.Traverse() if p.IsA(UsdLux.DomeLight))

    def edit(stage):
        UsdLux.DistantLight(stage.GetPrimAtPath(SUN)).GetIntensityAttr().Set(intensity if key else 0.0)
        light = _copy_sun(stage, "/Rig/Fill/Light", intensity / 4, rotate=-70.0)
        light.GetIntensityAttr().Set(intensity / 16 if fill else 0.0)
        light.CreateExposureAttr(2.0)                              # 2^2: a quarter of the key
        light.CreateColorAttr(Gf.Vec3f(1.0, 0.8, 0.6))
        if not sky:
            UsdGeom.Imageable(stage.GetPrimAtPath(dome.GetPath())).MakeInvisible()
    return edit


def test_the_volume_renders_a_key_a_fill_and_a_dome_as_the_sum_of_each_alone(tmp_path):
    """A studio's three-light set-up as a Karma or Arnold stage has it: the
    lights under a rig Xform, the key and the fill DistantLights from other
    directions (the fill warmer, with exposure instead of intensity), the dome.
    Light adds: the frame is the sum of three frames of the same stage with
    only one light on (the others at intensity 0 or invisible), each rendered
    on its own, and no light goes unsaid or unrendered."""
    args = ["--method", "volume", "--res", 40, 40, "-q"]
    frames = {}
    for name, on in (("all", {}), ("key", {"fill": False, "sky": False}), ("fill", {"key": False, "sky": False}),
                     ("sky", {"key": False, "fill": False})):
        path = _over(tmp_path, f"{name}.usda", _rig(**on))
        proc = run_sylva("render", path, *args, "-o", tmp_path / name / "f.####.exr", check=0)
        assert "note" not in proc.stderr, proc.stderr
        frames[name] = _rgb(tmp_path / name / "f.0001.exr")
    total = frames["key"][0] + frames["fill"][0] + frames["sky"][0]
    for name in ("key", "fill", "sky"):        # each light is seen in the frame
        assert frames[name][0].mean() > 0.02 * total.mean(), name
        np.testing.assert_array_equal(frames[name][1], frames["all"][1])       # light leaves alpha alone
    np.testing.assert_allclose(frames["all"][0], total, rtol=1e-4, atol=1e-5 * float(total.max()))
    assert _header_notes(tmp_path / "all" / "f.0001.exr") is None


@pytest.mark.parametrize("mode", ["blend", "paper"])
def test_the_impostors_render_a_fill_as_the_frame_of_the_fill_alone(tmp_path, mode):
    """Each DistantLight of the impostor frame is its own light pass, its
    trees baked in that light alone and its shadow cards facing it: the frame
    with a key, a fill and a dome is the frame without the fill plus the
    stage's frame with only the fill on (baked and rendered on its own, the
    fill its key sun), to the half floats the bakes hold; the fill is no note;
    and the frame is nearer the volume reference than the one without it."""
    args = ["--method", "impostor", "--impostor-mode", mode, "--res", 48, 48, "-q"]
    frames = {}
    for name, on in (("all", {}), ("nofill", {"fill": False}), ("fill", {"key": False, "sky": False})):
        path = _over(tmp_path, f"{name}.usda", _rig(**on))
        deep = ["--deep", 8] if name == "all" else []        # the passes' deep samples add as their pixels do
        proc = run_sylva("render", path, *args, *deep, "-o", tmp_path / name / "f.####.exr",
                         "--bake-dir", tmp_path / name / "bake", check=0)
        assert "note" not in proc.stderr, proc.stderr
        frames[name] = _rgb(tmp_path / name / "f.0001.exr")
    assert list((tmp_path / "all" / "bake").glob("*/*.sun1.atlas.exr"))
    assert not list((tmp_path / "nofill" / "bake").glob("*/*.sun1.atlas.exr"))
    total = frames["nofill"][0] + frames["fill"][0]
    assert frames["fill"][0].mean() > 0.05 * total.mean()        # the fill is seen
    for name in ("nofill", "fill"):
        np.testing.assert_array_equal(frames[name][1], frames["all"][1])       # light leaves alpha alone
    np.testing.assert_allclose(frames["all"][0], total, rtol=5e-3, atol=2e-3 * float(total.max()))
    assert _header_notes(tmp_path / "all" / "f.0001.exr") is None
    count, samples = _read_deep(tmp_path / "all" / "f.0001.deep.exr")
    flat = _flatten(count, samples)
    assert np.abs(flat[..., :3] - frames["all"][0]).max() <= 1e-3 * float(total.max())
    # against the reference, the fill is there: the frame without it is further off
    path = _over(tmp_path, "ref.usda", _rig())
    run_sylva("render", path, "--method", "volume", "--res", 48, 48, "-q", "-o", tmp_path / "ref" / "f.####.exr",
              check=0)
    ref = _rgb(tmp_path / "ref" / "f.0001.exr")[0]
    err = {k: float(np.abs(frames[k][0] - ref).mean()) for k in ("all", "nofill")}
    assert err["all"] < 0.5 * err["nofill"], err


def _studio_stage(tmp_path, zup: Path) -> Path:
    """A Maya-style stage of the same world: Y-up, everything under a root Xform
    turned -90 degrees about X, each part of the Z-up stage referenced in, the
    tree's reference instanceable."""
    parts = "\n".join(f"""
    def "{name}" (
        prepend references = @{zup}@</{name}>
    )
    {{{inner}
    }}""" for name, inner in (("World", '\n        over "Tree" (\n            instanceable = true\n        )\n        {\n        }'),
                              ("Lights", ""), ("Rig", ""), ("Cameras", "")))
    path = tmp_path / "studio.usda"
    path.write_text(f"""#usda 1.0
(
    endTimeCode = 48
    metersPerUnit = 1
    startTimeCode = 1
    upAxis = "Y"
)

def Xform "Studio"
{{
    float xformOp:rotateX = -90
    uniform token[] xformOpOrder = ["xformOp:rotateX"]
{parts}
}}
""")
    return path


def test_a_y_up_studio_stage_with_instancing_and_three_lights_renders_as_the_z_up_one(tmp_path):
    """The key, the fill and the dome over an instanceable tree, the whole world
    turned to Y-up under a root Xform (Maya's convention): both methods render
    the frame of the Z-up stage, the fill's pass included (no note). A sky card
    (facing the tree's own up, not the world's +Z) must not shadow the sun."""
    from sylva.tools import metrics

    zup = _over(tmp_path, "zup.usda", _rig())
    studio = _studio_stage(tmp_path, zup)
    assert Usd.Stage.Open(str(studio)).GetPrimAtPath("/Studio/World/Tree").IsInstance()
    for method in ("volume", "impostor"):
        frames = []
        for name, path, camera in (("z", zup, "/Cameras/orbit"), ("y", studio, "/Studio/Cameras/orbit")):
            proc = run_sylva("render", path, "--method", method, "--camera", camera, "--res", 48, 48, "-q",
                             "-o", tmp_path / method / name / "f.####.exr", "--bake-dir", tmp_path / name / "bake",
                             check=0)
            assert "note" not in proc.stderr, proc.stderr
            frames.append(_rgb(tmp_path / method / name / "f.0001.exr")[0])
        assert metrics.flip(frames[1], frames[0]) < 0.005, method


def test_light_and_shadow_linking_are_said_not_honoured(tmp_path):
    one = _read(SAMPLES / "single_tree.usda")

    def edit(stage):
        sun = UsdLux.LightAPI(stage.GetPrimAtPath(SUN))
        sun.GetLightLinkCollectionAPI().GetExcludesRel().AddTarget("/World/Tree")
        sun.GetShadowLinkCollectionAPI().GetIncludeRootAttr().Set(False)
        bulb = UsdLux.SphereLight.Define(stage, "/Lights/Bulb")
        bulb.CreateIntensityAttr(5.0)
        UsdLux.ShadowAPI.Apply(bulb.GetPrim()).CreateShadowEnableAttr(False)
        off = UsdLux.SphereLight.Define(stage, "/Lights/Off")      # emits nothing: its links change nothing
        off.CreateIntensityAttr(0.0)
        UsdLux.LightAPI(off.GetPrim()).GetLightLinkCollectionAPI().GetExcludesRel().AddTarget("/World/Tree")

    scene = _read(_over(tmp_path, "links.usda", edit))
    said = [n for n in scene.notes if n not in one.notes]
    assert len(said) == 3, said
    assert any(SUN in n and "light linking (collection:lightLink) is not honoured" in n for n in said)
    assert any(SUN in n and "shadow linking (collection:shadowLink) is not honoured" in n for n in said)
    assert any("/Lights/Bulb" in n and "inputs:shadow:enable" in n for n in said)
    # a light with its links at their defaults says nothing
    assert not [n for n in one.notes if "linking" in n]
