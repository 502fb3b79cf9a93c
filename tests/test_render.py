"""`sylva render` as a user runs it: EXR products with metadata, previews,
overrides, and clear failures that leave no partial output."""
import os

import numpy as np
import pytest

from sylva.io import imageio
from conftest import SAMPLES, run_sylva


def test_render_writes_exr_with_channels_metadata_and_preview(tmp_path):
    out = tmp_path / "frames" / "t.####.exr"
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--method", "volume", "--frames", "1,13",
                     "--res", "64", "48", "-o", out, check=0)
    assert "ALF_PROGRESS 100%" in proc.stderr   # not a terminal: farm progress lines
    for f in (1, 13):
        exr = tmp_path / "frames" / f"t.{f:04d}.exr"
        assert str(exr) in proc.stdout and exr.with_suffix(".png").is_file()
        chans, attrs = imageio.read_exr(exr)
        assert list(chans) == ["R", "G", "B", "A", "Z"] and chans["R"].shape == (48, 64)
        assert attrs["sylva:method"] == "volume" and attrs["sylva:frame"] == float(f)
        assert attrs["sylva:camera"] == "/Cameras/orbit" and "render_seconds" in attrs["sylva:timings"]
        a = chans["A"]
        assert 0.0 <= a.min() and a.max() <= 1.0 and np.isfinite(chans["R"]).all()
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        "t.0001.exr", "t.0001.png", "t.0013.exr", "t.0013.png"]


def test_frames_in_half_floats_uncompressed_without_preview_hold_the_float_frames_rounded(tmp_path):
    """--half --exr-compression none --no-preview: the header says none, R G B A
    are half floats and Z float, no PNG is written, and the pixels are the
    default (float, zip) frame's, each rounded to the nearest half float
    (numpy's rounding, independent of OpenImageIO's) and Z exactly."""
    import OpenImageIO as oiio

    common = ["--method", "volume", "--frames", "1", "--res", "40", "32", "-q", "-s", "sky_shadows=\"grid\""]
    run_sylva("render", SAMPLES / "single_tree.usda", *common, "-o", tmp_path / "a" / "f.####.exr", check=0)
    run_sylva("render", SAMPLES / "single_tree.usda", *common, "-o", tmp_path / "b" / "f.####.exr",
              "--half", "--exr-compression", "none", "--no-preview", check=0)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["f.0001.exr"]
    assert (tmp_path / "a" / "f.0001.png").is_file()
    inp = oiio.ImageInput.open(str(tmp_path / "b" / "f.0001.exr"))
    try:
        spec = inp.spec()
        assert spec.getattribute("compression") == "none"
        formats = dict(zip(spec.channelnames, [str(f) for f in spec.channelformats]))
        assert formats == {"R": "half", "G": "half", "B": "half", "A": "half", "Z": "float"}, formats
    finally:
        inp.close()
    full, half = imageio.read_exr(tmp_path / "a" / "f.0001.exr")[0], imageio.read_exr(tmp_path / "b" / "f.0001.exr")[0]
    for c in "RGBA":
        np.testing.assert_array_equal(half[c], full[c].astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(half["Z"], full["Z"])
    assert full["A"].max() > 0.1         # the tree is in the frame


def test_frames_differ_as_the_camera_moves(tmp_path):
    bake = ["--bake-dir", tmp_path / "bake"]          # one bake for both jobs (made by the first)
    run_sylva("render", SAMPLES / "single_tree.usda", "--frames", "1,13", "--res", "48", "48",
              "-o", tmp_path / "f.$F4.exr", "-q", *bake, check=0)
    a = imageio.read_exr(tmp_path / "f.0001.exr")[0]["G"]
    b = imageio.read_exr(tmp_path / "f.0013.exr")[0]["G"]
    assert np.abs(a - b).mean() > 1e-3
    # frame 13 after frame 1 in one process (one stage, its clips re-stitched in
    # between) is frame 13 rendered alone
    run_sylva("render", SAMPLES / "single_tree.usda", "--frames", "13", "--res", "48", "48",
              "-o", tmp_path / "alone" / "f.$F4.exr", "-q", *bake, check=0)
    alone = imageio.read_exr(tmp_path / "alone" / "f.0013.exr")[0]
    after = imageio.read_exr(tmp_path / "f.0013.exr")[0]
    for c in "RGBAZ":
        np.testing.assert_array_equal(after[c], alone[c])


def test_default_output_follows_the_render_product(tmp_path):
    run_sylva("render", SAMPLES / "single_tree.usda", "--res", "32", "32", "-q", cwd=tmp_path, check=0)
    assert (tmp_path / "render" / "single_tree.0001.exr").is_file()


@pytest.mark.parametrize("args,message", [
    (["--frames", "1:x"], "--frames '1:x': bad frame spec"),
    (["--camera", "/Nope"], "/Nope: camera prim not found"),
    (["--method", "auto", "--error-budget", "-1"], "--error-budget"),
    (["--method", "raytrace"], "unknown delegate plugin 'raytrace'; known: auto, impostor, volume"),
    (["--res", "0", "10"], "must be positive"),
    (["--frames", "1,2", "-o", "single.exr"], "need #### or $F4"),
    (["--exr-compression", "dwaa"], "--exr-compression: invalid choice: 'dwaa'"),
])
def test_bad_input_exits_2_with_a_message_and_no_output(tmp_path, args, message):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "-q", *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not any(tmp_path.rglob("*.exr"))


def test_unwritable_output_exits_2_and_leaves_nothing(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(locked, 0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere; use a path under a file instead")
        target = locked / "f.####.exr"
    finally:
        pass
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--res", "16", "16", "-q", "-o", target)
    os.chmod(locked, 0o700)
    assert proc.returncode == 2 and "cannot write output" in proc.stderr
    assert list(locked.iterdir()) == []


def test_output_under_a_file_is_a_clear_error(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder")
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--res", "16", "16", "-q",
                     "-o", blocker / "f.####.exr")
    assert proc.returncode == 2 and "cannot write output" in proc.stderr and "Traceback" not in proc.stderr


def test_stage_without_camera_is_an_input_error(tmp_path):
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    proc = run_sylva("render", tmp_path / "empty.usda", "-q")
    assert proc.returncode == 2 and "no camera on the stage" in proc.stderr


def test_every_render_product_is_written(tmp_path):
    from pxr import Usd, UsdRender

    stage = Usd.Stage.Open(str(SAMPLES / "single_tree.usda"))
    layer = stage.GetRootLayer()
    copy = tmp_path / "two_products.usda"
    layer.Export(str(copy))
    stage = Usd.Stage.Open(str(copy))
    stage.GetRootLayer().subLayerPaths.clear()
    beauty = UsdRender.Product(stage.GetPrimAtPath("/Render/Products/beauty"))
    beauty.GetProductNameAttr().Set(str(tmp_path / "beauty.####.exr"))
    depth = UsdRender.Product.Define(stage, "/Render/Products/depth")
    depth.CreateProductNameAttr(str(tmp_path / "depth.####.exr"))
    depth.CreateOrderedVarsRel().SetTargets(["/Render/Vars/depth"])
    settings = UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings"))
    settings.GetProductsRel().AddTarget(depth.GetPath())
    stage.Save()
    # assets are referenced relative to the sample folder: point them there
    text = copy.read_text().replace("@./assets/", f"@{SAMPLES}/assets/")
    copy.write_text(text)
    run_sylva("render", copy, "--method", "volume", "--res", "24", "24", "-q", check=0)
    assert list(imageio.read_exr(tmp_path / "beauty.0001.exr")[0]) == ["R", "G", "B", "A", "Z"]
    assert list(imageio.read_exr(tmp_path / "depth.0001.exr")[0]) == ["Z"]
    assert not (tmp_path / "depth.0001.png").exists()


def test_broken_reference_stops_render_and_bake(sample_copy, tmp_path):
    (sample_copy / "layout/forest_layout.usda").unlink()
    for cmd in (["render", "--method", "volume"], ["bake"], ["render"]):
        proc = run_sylva(cmd[0], sample_copy / "forest.usda", *cmd[1:], "-q" if cmd[0] == "render" else "--explain",
                         *(["-o", tmp_path / "o" / "f.####.exr"] if cmd[0] == "render" else []))
        assert proc.returncode == 2, proc.stderr
        assert "does not compose" in proc.stderr and "/World/Forest" in proc.stderr
        assert "forest_layout.usda" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").rglob("*.exr"))


def test_compare_charts_time_against_error(tmp_path):
    import json

    proc = run_sylva("compare", SAMPLES / "single_tree.usda", "--frames", "1,7", "--res", "48", "48",
                     "--lod-targets", "1,0.25", "-o", tmp_path / "cmp", check=0)
    result = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert set(result["summary"]) == {"blend-1", "blend-0.25", "paper-1", "paper-0.25", "auto-0.075", "auto-0.035"}
    for rows in result["impostor"].values():
        assert [r["frame"] for r in rows] == [1.0, 7.0]
        assert all(0 <= r["flip"] < 0.2 and r["impostor_seconds"] > 0 for r in rows)
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 1000
    assert "chart:" in proc.stdout
    bad = run_sylva("compare", SAMPLES / "single_tree.usda", "--lod-targets", "0", "-o", tmp_path / "bad")
    assert bad.returncode == 2 and "--lod-targets" in bad.stderr


@pytest.mark.slow
def test_a_whole_shot_of_consecutive_frames_renders_at_full_resolution(tmp_path, shot_bake):
    """The main job as users run it: 24 consecutive frames of the sample forest
    at the stage's own 1280x720, one process, every frame written and distinct.
    The shot's bake is the suite's (shot_bake: what this render would bake, made
    once for the suite's tests; the bake's own job is test_bake's)."""
    out = tmp_path / "shot" / "forest.####.exr"
    proc = run_sylva("render", SAMPLES / "forest.usda", "--frames", "41:64", "-o", out, "-q", "--bake-dir", shot_bake,
                     check=0)
    frames = [tmp_path / "shot" / f"forest.{f:04d}.exr" for f in range(41, 65)]
    assert proc.stdout.split() == [str(f) for f in frames]
    previous = None
    for f in frames:
        pixels, attrs = imageio.read_exr(f)
        assert pixels["R"].shape == (720, 1280) and np.isfinite(pixels["R"]).all()
        assert 0.2 < float(np.mean(pixels["A"])) <= 1.0
        if previous is not None:
            assert np.abs(pixels["R"] - previous).mean() > 1e-4, f"{f} repeats the frame before it"
        previous = pixels["R"]


def test_delegate_settings_from_the_command_line_reach_the_delegate(tmp_path):
    from sylva import registry
    from sylva.scene import scene_index

    run_sylva("render", SAMPLES / "single_tree.usda", "--method", "volume", "--res", "40", "24", "-q",
              "-s", "light_step=0.5", "-s", "sun_shadows=grid", "-o", tmp_path / "s.exr", check=0)
    chans, attrs = imageio.read_exr(tmp_path / "s.exr")
    import json

    # the header holds every setting the frame was made with: the two given, the rest at their
    # documented defaults (README, `sylva plugins volume`)
    header = json.loads(attrs["sylva:delegateSettings"])
    assert header["light_step"] == 0.5 and header["sun_shadows"] == "grid"
    assert header["step"] == 0.5 and header["sky_shadows"] == "hybrid" and header["subsamples"] == 1
    scene = scene_index.read_scene(scene_index.open_stage(SAMPLES / "single_tree.usda"), 1, resolution=(40, 24))
    volume = registry.load("volume", "delegate")
    want = volume.render(scene, {"light_step": 0.5, "sun_shadows": "grid"})["color"]
    default = volume.render(scene, {})["color"]
    got = np.stack([chans[c] for c in "RGB"], -1)
    np.testing.assert_array_equal(got, want)
    assert np.abs(got - default).max() > 1e-3          # the settings changed the frame


@pytest.mark.parametrize("pair,message", [
    ("nope=1", "-s nope: not a setting of the volume delegate"),
    ("light_step=abc", "-s light_step='abc': a finite number from 0 to 1000"),
    ("light_step", "give KEY=VALUE"),
    ("sun_shadows=phong", "-s sun_shadows='phong': one of exact, grid, hybrid"),
    ("sky_stride=0", "-s sky_stride=0: a whole number from 1 to 64"),
])
def test_bad_delegate_settings_stop_before_any_work(tmp_path, pair, message):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--method", "volume", "-s", pair, "-o",
                     tmp_path / "x.exr")
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("method,pair,message", [
    ("impostor", "lod=0.5", "-s lod: use --lod-target"),
    ("auto", "lod=0.5", "-s lod: use --lod-target"),          # auto drew at the forest's lod, silently
    ("auto", "mode=paper", "-s mode: use --impostor-mode"),
    ("impostor", "mode=paper", "-s mode: use --impostor-mode"),
])
def test_a_setting_the_job_sets_itself_is_refused_before_the_bake(tmp_path, method, pair, message):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--method", method, "-s", pair, "-o",
                     tmp_path / "out" / "x.exr", "--bake-dir", tmp_path / "bake")
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert not (tmp_path / "bake").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize("delegate,setting", [("volume", "light_stpe"), ("impostor", "iteration")])
def test_a_delegate_called_directly_refuses_a_setting_it_does_not_know(delegate, setting):
    """Settings reach a delegate from other callers than the CLI (the bake, compare, a
    studio's own script): a misspelt one is an error naming it, not a silent default."""
    from sylva import registry
    from sylva.errors import InputError
    from sylva.scene import scene_index

    scene = scene_index.read_scene(scene_index.open_stage(SAMPLES / "single_tree.usda"), 1, resolution=(8, 8))
    with pytest.raises(InputError, match=f"unknown setting.*{setting}"):
        registry.load(delegate, "delegate").render(scene, {setting: 1})


def test_standard_exr_attributes_put_the_world_where_the_pixels_show_it(tmp_path):
    """worldToCamera, worldToNDC, framesPerSecond and timeCode as OpenEXR
    defines them (read back with the OpenEXR library, not OpenImageIO): the
    centre of a small opaque box off the view axis lands, through worldToNDC,
    on the centroid of its pixels in the reference render."""
    import OpenEXR
    from pxr import Gf
    from helpers_stages import box_asset, stage_with_volumes

    path, dims = box_asset(tmp_path, n=5, value=60.0)
    centre = np.array([1.3, -0.7, 0.9])
    xf = Gf.Matrix4d().SetTranslate(Gf.Vec3d(*(centre - 0.5)))       # the box spans 0..1 (4 voxels of 0.25)
    eye, target = np.array([9.0, -12.0, 5.0]), np.array([0.0, 0.0, 1.0])
    stage = stage_with_volumes(tmp_path, [(path, dims, xf)], eye, target, res=(96, 64), focal=35.0, aperture=20.0)
    stage.SetStartTimeCode(1), stage.SetEndTimeCode(100), stage.SetTimeCodesPerSecond(25)
    stage.SetFramesPerSecond(25)
    stage.GetRootLayer().Export(str(tmp_path / "box.usda"))
    run_sylva("render", tmp_path / "box.usda", "--method", "volume", "--frames", "90", "-o", tmp_path / "b.####.exr",
              "-q", check=0)
    h = OpenEXR.File(str(tmp_path / "b.0090.exr")).header()
    w2c, w2ndc = np.asarray(h["worldToCamera"], np.float64), np.asarray(h["worldToNDC"], np.float64)
    # camera space: the eye at the origin, the target straight ahead at +z
    np.testing.assert_allclose(np.append(eye, 1) @ w2c, [0, 0, 0, 1], atol=1e-4)
    np.testing.assert_allclose((np.append(target, 1) @ w2c)[:3], [0, 0, np.linalg.norm(target - eye)], atol=1e-4)
    ndc = np.append(target, 1) @ w2ndc
    np.testing.assert_allclose(ndc[:2] / ndc[3], [0.5, 0.5], atol=1e-6)
    ndc = np.append(centre, 1) @ w2ndc
    want = ndc[:2] / ndc[3] * (96, 64) - 0.5                            # pixel (column, row) of the box centre
    a = imageio.read_exr(tmp_path / "b.0090.exr")[0]["A"]
    rows, cols = np.mgrid[0:64, 0:96]
    got = np.array([(a * cols).sum(), (a * rows).sum()]) / a.sum()
    assert a.sum() > 10 and np.abs(got - want).max() < 0.35, (got, want)
    assert float(h["framesPerSecond"]) == 25.0
    tc = h["timeCode"]
    assert (tc.hours, tc.minutes, tc.seconds, tc.frame) == (0, 0, 3, 15)  # frame 90 at 25 fps: 00:00:03:15


def test_the_frame_writer_keeps_order_and_raises_a_failed_write():
    import threading

    from sylva.jobs.render import FrameWriter

    done, main = [], threading.get_ident()
    writer = FrameWriter()
    for n in range(5):
        writer.submit(lambda n=n: done.append((n, threading.get_ident())))
    writer.close()
    assert [n for n, _ in done] == list(range(5))
    assert all(ident != main for _, ident in done)      # written off the render thread

    def fail():
        raise OSError("f.0002.exr: no space left on device")

    writer = FrameWriter()
    writer.submit(fail)
    writer._queue.join()
    with pytest.raises(OSError, match="f.0002.exr"):
        writer.submit(lambda: done.append("after"))    # the next frame learns of it
    writer.close()
    assert "after" not in done

    writer = FrameWriter()
    writer.submit(fail)
    with pytest.raises(OSError, match="no space"):
        writer.close()                                 # or the job's end
