"""The in-memory render path (shot.Shot): records from the emit straight into
the impostor delegate, the static scene read once, and files only on request."""
import numpy as np
import pytest
from pxr import Sdf, Usd

from sylva import registry
from sylva.io import imageio
from sylva.jobs import bake as bake_mod, emit as emit_mod
from sylva.plugins.impostor import shot as shot_mod
from sylva.method import viewtex
from sylva.scene import scene_index
from conftest import SAMPLES, run_sylva

RES = (160, 90)


@pytest.fixture(scope="module")
def forest_bake(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("forest")
    bake_mod.bake(SAMPLES / "forest.usda", "1:120", bake_dir=tmp / "bake", resolution=RES, max_resolution=32,
                  out=lambda m: None)
    return tmp / "bake"


def _shot(bake_dir, mode, **kw):
    return shot_mod.Shot(SAMPLES / "forest.usda", bake_dir, mode=mode, resolution=RES, say=lambda m: None, **kw)


GATHER = {"warp": "gather", "view_error": 1.0, "iterations": 2}


@pytest.mark.parametrize("synthesis", [{}, GATHER], ids=["splat", "gather"])
def test_records_in_memory_render_as_the_written_layers_read_back(forest_bake, tmp_path, synthesis):
    """The paper mode in memory against the files `sylva emit` writes, read back
    through USD (clips and all) into the same delegate: the same pixels."""
    emit_dir = tmp_path / "emit"
    emit_mod.emit(SAMPLES / "forest.usda", "20,55", bake_dir=forest_bake, emit_dir=emit_dir, resolution=RES,
                  out=lambda m: None, synthesis=viewtex.Synthesis(**synthesis))
    stage = emit_mod.open_with_bake(SAMPLES / "forest.usda", forest_bake)
    stage.GetSessionLayer().subLayerPaths.insert(0, str(emit_dir / "forest.emit.usda"))
    delegate = registry.load("impostor", "delegate")
    job = _shot(forest_bake, "paper", delegate_settings=synthesis)
    for f in (20.0, 55.0):
        from_files = delegate.render(scene_index.read_scene(stage, f, resolution=RES), {"mode": "paper"})
        in_memory, _ = job.render(f)
        assert len(scene_index.read_scene(stage, f, resolution=RES).billboards) > 10
        for aov in ("color", "alpha", "depth"):
            assert np.array_equal(from_files[aov], in_memory[aov]), (f, aov)
    before = sorted(p.name for p in emit_dir.iterdir())
    job.render(56.0)
    assert sorted(p.name for p in emit_dir.iterdir()) == before      # in memory: nothing written


@pytest.mark.parametrize("mode,settings", [("blend", {}), ("paper", {}), ("paper", GATHER)],
                         ids=["blend", "paper", "paper-gather"])
def test_a_frame_after_others_equals_the_frame_alone(forest_bake, mode, settings):
    """What a shot keeps (static scene, bakes, shadow maps, packed tiles, view
    textures) changes no pixel: frame 57 after 41 and 56 equals 57 alone."""
    job = _shot(forest_bake, mode, delegate_settings=settings)
    for f in (41.0, 56.0):
        job.render(f)
    later, timings = job.render(57.0)
    if settings:
        assert timings["view_textures_reused"] > 0, "no texture was reused: the case is not exercised"
    alone, _ = _shot(forest_bake, mode, delegate_settings=settings).render(57.0)
    for aov in ("color", "alpha", "depth"):
        assert np.array_equal(later[aov], alone[aov]), aov


def test_only_the_camera_is_read_per_frame_unless_more_is_animated(forest_bake, tmp_path):
    job = _shot(forest_bake, "blend")
    assert job.camera_only("/Cameras/main")
    a, b = job.scene(10.0), job.scene(11.0)
    assert a.prototypes is b.prototypes and a.instances is b.instances      # read once
    assert not np.array_equal(a.camera.to_world, b.camera.to_world)
    # a shot whose forest moves: the instances are read again every frame
    moving = tmp_path / "moving.usda"
    layer = Sdf.Layer.CreateNew(str(moving))
    layer.subLayerPaths.append(str(SAMPLES / "forest.usda"))
    layer.Save()
    stage = Usd.Stage.Open(str(moving))
    attr = stage.GetPrimAtPath("/World/Forest").GetAttribute("positions")
    pos = np.asarray(attr.Get())
    attr.Set(pos, 10.0)
    attr.Set(pos + np.float32([6.0, 0.0, 0.0]), 11.0)
    stage.GetRootLayer().Save()
    moving_bake = tmp_path / "bake"      # its own: the instances' directions change the demand (of the two
    bake_mod.bake(moving, "10:11", bake_dir=moving_bake, resolution=RES, max_resolution=32,   # frames drawn)
                  out=lambda m: None)
    job = shot_mod.Shot(moving, moving_bake, mode="blend", resolution=RES, say=lambda m: None)
    assert not job.camera_only("/Cameras/main")
    a, b = job.scene(10.0), job.scene(11.0)
    assert np.allclose(b.instances.to_world[:, 0, 3] - a.instances.to_world[:, 0, 3], 6.0)
    # and the render follows them: frame 11 after 10 equals frame 11 of a fresh job
    job.render(10.0)
    later, _ = job.render(11.0)
    fresh, _ = shot_mod.Shot(moving, moving_bake, mode="blend", resolution=RES, say=lambda m: None).render(11.0)
    assert np.array_equal(later["color"], fresh["color"])
    still, _ = _shot(forest_bake, "blend").render(11.0)
    assert np.abs(still["color"] - later["color"]).max() > 0.05


def test_render_writes_no_per_frame_files_unless_asked_and_then_what_emit_writes(tmp_path, shot_bake):
    # one bake for the three jobs (the suite's bake of the shot, which serves these smaller frames):
    # what is checked is what each writes beside it
    args = ["--frames", "40:41", "--res", *map(str, RES), "-q", "--bake-dir", shot_bake]
    run_sylva("render", SAMPLES / "forest.usda", *args, "-o", tmp_path / "a" / "f.####.exr", check=0)
    assert not (tmp_path / "a" / "emit").exists()
    assert sorted(p.name for p in (tmp_path / "a").glob("f.*")) == ["f.0040.exr", "f.0040.png", "f.0041.exr",
                                                                     "f.0041.png"]
    run_sylva("render", SAMPLES / "forest.usda", *args, "--write-emit", "-o", tmp_path / "b" / "f.####.exr",
              check=0)
    run_sylva("emit", SAMPLES / "forest.usda", "--frames", "40:41", "--res", *map(str, RES), "--bake-dir",
              shot_bake, "--emit-dir", tmp_path / "c", check=0)
    written = sorted(p.name for p in (tmp_path / "b" / "emit").iterdir() if not p.name.startswith("."))
    assert written == sorted(p.name for p in (tmp_path / "c").iterdir() if not p.name.startswith("."))
    for f in ("0040", "0041"):
        a = imageio.read_exr(tmp_path / "b" / "emit" / f"forest.views.{f}.exr")[0]
        c = imageio.read_exr(tmp_path / "c" / f"forest.views.{f}.exr")[0]
        assert all(np.array_equal(a[k], c[k]) for k in "RGBAZ")
    # the frames themselves do not depend on --write-emit
    for f in ("0040", "0041"):
        a = imageio.read_exr(tmp_path / "a" / f"f.{f}.exr")[0]
        b = imageio.read_exr(tmp_path / "b" / f"f.{f}.exr")[0]
        assert all(np.array_equal(a[k], b[k]) for k in "RGBA")


def test_a_later_job_reads_the_ground_sky_maps_an_earlier_one_kept(forest_bake, monkeypatch):
    """The ground's sky-map tiles (the longest part of a job's setup) are kept beside
    the bakes: another job of the shot (a farm chunk) reads them instead of making
    them again, and a file that does not read back whole is made again."""
    from sylva.method import packing

    first = _shot(forest_bake, "blend").render(55)[0]
    kept = list((forest_bake / "groundsky").glob("*.npz"))
    assert len(kept) == 1

    def boom(*a, **k):
        raise AssertionError("the ground's sky maps were made again")

    monkeypatch.setattr(packing, "surface_sky", boom)
    again = _shot(forest_bake, "blend").render(55)[0]
    assert np.array_equal(first["color"], again["color"])
    monkeypatch.undo()
    kept[0].write_bytes(b"not an npz")
    healed = _shot(forest_bake, "blend").render(55)[0]
    assert np.array_equal(first["color"], healed["color"])
    with np.load(kept[0]) as f:
        assert f["values"].size > 0 and len(f["tiles"]) > 0


def test_the_ground_sky_tiles_a_frame_makes_are_those_it_reads(forest_bake, tmp_path):
    """The impostor's ground reads the sky map in tiles made around its rays' ground
    hits: a frame makes some tiles, not all, shows no texel left unmade (NaN), and
    is bit for bit the frame rendered with every tile made."""
    import shutil

    bake = tmp_path / "bake"
    shutil.copytree(forest_bake, bake, ignore=shutil.ignore_patterns("groundsky"))
    job = _shot(bake, "blend")
    first = job.render(55)[0]
    assert not np.isnan(first["color"]).any()
    (forest, tiles), = job.cache.values("ground-sky")
    assert 0 < tiles.tiles_done() < tiles.tiles_total()
    tiles.fill_all(forest)
    again = job.render(55)[0]
    assert all(np.array_equal(first[k], again[k]) for k in ("color", "alpha", "depth"))


@pytest.mark.parametrize("method", ["impostor", "volume"])
def test_a_render_job_opens_its_stage_once(tmp_path, monkeypatch, method):
    """`sylva render` of several frames opens the stage once (the checks, the bake and
    the shot share it), counted at USD's own Usd.Stage.Open."""
    from sylva.jobs import render

    opened = []
    real_open = Usd.Stage.Open

    def counting_open(*args, **kw):
        opened.append(str(args[0]) if args else "")
        return real_open(*args, **kw)

    monkeypatch.setattr(Usd.Stage, "Open", counting_open)
    job = render.RenderJob(stage=str(SAMPLES / "single_tree.usda"), frames="1,2", res=(24, 16), method=method,
                           output=str(tmp_path / "f.####.exr"), quiet=True)
    stage, frames, method, out_dir = render.check_job(job)
    written = render.render_frames(job, stage, frames, method, out_dir)
    assert len(written) == 2 and all(p.is_file() for p in written)
    assert [p for p in opened if p.endswith("single_tree.usda")] == [str(SAMPLES / "single_tree.usda")], opened


def test_the_blend_mode_maps_its_levels_from_beside_the_atlas_and_heals_them(forest_bake, tmp_path):
    """The stored levels kept beside each atlas (viewblend.load_levels) give the
    pixels of decoding the atlases (a read-only copy of the bake, where nothing
    can be kept), are mapped and not re-made by the next process, and a
    truncated, garbage or stale index or array is made again, the frame unchanged."""
    import os
    import shutil

    from sylva.method import viewblend

    bake_dir = tmp_path / "bake"
    shutil.copytree(forest_bake, bake_dir)
    for f in list(bake_dir.rglob("*.levels.*")):
        f.unlink()
    ro = tmp_path / "ro"
    shutil.copytree(bake_dir, ro)
    decoded, _ = _shot(ro, "blend").render(55.0)
    for p in ro.rglob("*"):
        os.chmod(p, 0o555 if p.is_dir() else 0o444)
    os.chmod(ro, 0o555)
    try:
        if not os.access(ro, os.W_OK):      # as root every folder is writable: the decode is the one above
            decoded_ro, _ = _shot(ro, "blend").render(55.0)
            assert np.array_equal(decoded_ro["color"], decoded["color"])
            assert not list(ro.rglob("*.levels.*"))
    finally:
        for p in [ro, *ro.rglob("*")]:
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
    first, _ = _shot(bake_dir, "blend").render(55.0)
    kept = sorted(bake_dir.rglob("*.levels.*"))
    assert len(kept) == 2 * len(list(bake_dir.glob("*/*.atlas.exr"))) >= 16
    stamps = {p: p.stat().st_mtime_ns for p in kept}
    calls = []
    real = viewtex.load_bake
    viewtex.load_bake = lambda *a, **k: calls.append(a) or real(*a, **k)
    try:
        second, _ = _shot(bake_dir, "blend").render(55.0)
        assert calls == []                                    # mapped: no atlas decoded
        assert {p: p.stat().st_mtime_ns for p in kept} == stamps
        oak_npy, oak_index = viewblend.levels_paths(bake_dir / "oak" / "oak.atlas.exr")
        pine_npy, pine_index = viewblend.levels_paths(bake_dir / "pine" / "pine.atlas.exr")
        birch_npy, birch_index = viewblend.levels_paths(bake_dir / "birch" / "birch.atlas.exr")
        oak_npy.write_bytes(oak_npy.read_bytes()[:1000])      # truncated
        pine_index.write_text("{garbage")                     # does not parse
        meta = birch_index.read_text().replace('"atlasSha256":"', '"atlasSha256":"0')   # made from another atlas
        birch_index.write_text(meta)
        healed, _ = _shot(bake_dir, "blend").render(55.0)
        assert sorted(a[0].name for a in calls) == ["birch.atlas.exr", "oak.atlas.exr", "pine.atlas.exr"]
    finally:
        viewtex.load_bake = real
    for aov in ("color", "alpha", "depth"):
        assert np.array_equal(first[aov], decoded[aov]), aov
        assert np.array_equal(second[aov], decoded[aov]), aov
        assert np.array_equal(healed[aov], decoded[aov]), aov
    calls.clear()
    viewtex.load_bake = lambda *a, **k: calls.append(a) or real(*a, **k)
    try:
        _shot(bake_dir, "blend").render(55.0)
    finally:
        viewtex.load_bake = real
    assert calls == []                                        # healed for good
