"""Sylva as a farm tool under bad input, broken caches, kills and signals, run
as users run it (the CLI in a fresh interpreter). Each case states what a user
sees: exit 2 and one line naming the culprit before any work, caches that
heal, nothing written outside the folders given, nothing half-written."""
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd

from sylva.io import files, imageio
from conftest import SAMPLES, run_sylva

pytestmark = pytest.mark.cli_subprocess

ST = "single_tree.usda"


def _tree(root: Path) -> dict:
    """Every path under root with (size, mtime, inode): what a run changed."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns, p.stat().st_ino)
            for p in sorted(root.rglob("*")) if p.is_file()}


def _one_line_error(proc, *needles):
    lines = [l for l in proc.stderr.splitlines() if not l.startswith("ALF_PROGRESS")]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# -- options: checked before any work, one line, exit 2, nothing written ------------------------------------------

@pytest.mark.parametrize("argv,needle", [
    (["render", ST, "--frames", ""], "--frames ''"),
    (["render", ST, "--frames", "1:100000000"], "more than 100,000 frames"),
    (["render", ST, "-o", "out/"], "is a folder"),
    (["render", ST, "-o", "out/f.####.jpg"], "Sylva writes OpenEXR"),
    (["render", ST, "--lod-target", "0"], "--lod-target 0"),
    (["render", ST, "--lod-target", "-1"], "--lod-target -1"),
    (["render", ST, "--lod-target", "nan"], "--lod-target nan"),
    (["render", ST, "--lod-target", "inf"], "--lod-target inf"),
    (["render", ST, "--res", "100000", "100000"], "--res 100000 100000"),
    (["render", ST, "--res", "30000", "30000"], "GiB"),
    (["render", ST, "--scheduler", "not a url"], "--scheduler 'not a url'"),
    (["render", ST, "--bake-dir", "afile"], "--bake-dir afile: is a file"),
    (["render", ST, "--emit-dir", "afile/sub"], "afile is a file"),
    (["bake", ST, "--max-resolution", "0"], "--max-resolution 0"),
    (["bake", ST, "--bake-dir", "afile"], "--bake-dir afile: is a file"),
    (["emit", ST, "--lod-target", "nan"], "--lod-target nan"),
    (["trees", "t", "--height", "nan"], "--height nan"),
    (["trees", "t", "--size", "100000"], "--size 100000"),
    (["trees", "t", "--size", "1800"], "GiB"),
    (["trees", "afile"], "afile: is a file"),
    # settings checked against their domains, NaN and inf included (step=Infinity used to crash the kernel)
    (["render", ST, "--method", "volume", "-s", "step=Infinity"], "-s step=inf"),
    (["render", ST, "--method", "volume", "-s", "light_step=Infinity"], "-s light_step=inf"),
    (["render", ST, "--method", "volume", "-s", "exact_above=NaN"], "-s exact_above=nan"),
    (["render", ST, "--method", "volume", "-s", "subsamples=2.5"], "-s subsamples=2.5"),
    (["render", ST, "--method", "volume", "-s", "sky_directions=100000000"], "-s sky_directions=100000000"),
    (["render", ST, "--chunk", "2"], "--chunk 2"),            # without --scheduler it meant nothing, silently
    (["render", ST, "--chunk", "0"], "--chunk 0"),
    (["render", ST, "--deep", "0"], "--deep 0"),
    (["trees", "t", "--seed", "-1"], "--seed -1"),              # a traceback from numpy's generator
    (["render", ST, "-s", "near=volumes"], "near='volumes'"),
    (["render", ST, "-s", "near_radii=-1"], "near_radii=-1"),
    (["render", ST, "-s", "near_radii=Infinity"], "near_radii=inf"),
    (["render", ST, "-s", "near_radii=true"], "near_radii=True: a number"),
])
def test_bad_options_stop_before_any_work(sample_copy, argv, needle):
    (sample_copy / "afile").write_text("not a folder")
    before = _tree(sample_copy)
    t0 = time.perf_counter()
    proc = run_sylva(*argv, cwd=sample_copy)
    _one_line_error(proc, needle)
    assert time.perf_counter() - t0 < 60            # no hang (1:100000000 used to)
    assert _tree(sample_copy) == before               # nothing made, nothing touched


# -- values in the stage ------------------------------------------------------------------------------------------

def _set(stage_file: Path, prim: str, attr: str, value, type_name=None):
    stage = Usd.Stage.Open(str(stage_file))
    p = stage.GetPrimAtPath(prim)
    a = p.GetAttribute(attr)
    if not a:
        a = p.CreateAttribute(attr, type_name)
    a.Set(value)
    stage.GetRootLayer().Save()


def _colour_temperature(sample_copy: Path, kelvin: float):
    _set(sample_copy / ST, "/Lights/Sun", "inputs:enableColorTemperature", True)
    _set(sample_copy / ST, "/Lights/Sun", "inputs:colorTemperature", kelvin)


def _ground_indices(sample_copy: Path, value: int):
    stage = Usd.Stage.Open(str(sample_copy / ST))
    attr = stage.GetPrimAtPath("/World/Ground").GetAttribute("faceVertexIndices")
    idx = list(attr.Get())
    idx[0] = value
    attr.Set(idx)
    stage.GetRootLayer().Save()


def _camera_sample(sample_copy: Path, time_code: float, value: float):
    """The orbit camera's transform at one time sample set to value everywhere."""
    stage = Usd.Stage.Open(str(sample_copy / ST))
    attr = stage.GetPrimAtPath("/Cameras/orbit").GetAttribute("xformOp:transform")
    assert attr.GetNumTimeSamples() > 2
    attr.Set(Gf.Matrix4d(*([value] * 16)), time_code)
    stage.GetRootLayer().Save()


def _set_asset_name(sample_copy: Path, name: str):
    asset = sample_copy / "assets/trees/oak/oak.usda"
    text = asset.read_text()
    assert 'string name = "oak"' in text
    asset.write_text(text.replace('string name = "oak"', f'string name = "{name}"'))


@pytest.mark.parametrize("mutate,needle", [
    (lambda s: _set(s / ST, "/Lights/Sun", "inputs:intensity", -10.0), "/Lights/Sun.inputs:intensity: -10"),
    (lambda s: _set(s / ST, "/Lights/Sun", "inputs:intensity", float("nan")), "/Lights/Sun.inputs:intensity: nan"),
    (lambda s: _set(s / ST, "/Lights/Sky", "inputs:color", (0.5, -1.0, 0.5)), "/Lights/Sky.inputs:color"),
    (lambda s: _set(s / ST, "/Cameras/orbit", "clippingRange", (100.0, 1.0)), "/Cameras/orbit.clippingRange"),
    (lambda s: _set(s / ST, "/Cameras/orbit", "clippingRange", (-1.0, 100.0)), "/Cameras/orbit.clippingRange"),
    (lambda s: _set(s / "assets/trees/oak/oak.payload.usda", "/oak/volume", "sylva:shading", "phong"),
     "/World/Tree/volume.sylva:shading: 'phong'"),
    (lambda s: _set(s / "assets/trees/oak/oak.payload.usda", "/oak/volume/density", "densityScale", -2.0),
     "densityScale: -2"),
    (lambda s: _set(s / ST, "/Render/Settings", "resolution", Gf.Vec2i(100000, 100000)),
     "/Render/Settings.resolution 100000 100000"),
    (lambda s: _colour_temperature(s, float("nan")), "/Lights/Sun.inputs:colorTemperature: nan"),   # crashed
    (lambda s: _colour_temperature(s, -1.0), "/Lights/Sun.inputs:colorTemperature: -1"),
    (lambda s: _set(s / "assets/trees/oak/oak.payload.usda", "/oak/volume", "sylva:gamma", 0.0),
     "/World/Tree/volume.sylva:gamma: 0.0"),                                                      # a traceback
    (lambda s: _ground_indices(s, -1), "/World/Ground.faceVertexIndices"),                         # was accepted
    (lambda s: _camera_sample(s, 2.0, float("nan")), "/Cameras/orbit: its transform at time 2"),  # was exit 0
])
@pytest.mark.parametrize("method", ["volume", "impostor"])
def test_bad_values_in_the_stage_name_prim_and_attribute(sample_copy, mutate, needle, method):
    from pxr import Sdf as _Sdf  # noqa: F401  (value types below are Python floats/tuples)

    mutate(sample_copy)
    before = _tree(sample_copy)
    res = [] if "resolution" in needle else ["--res", "32", "18"]
    proc = run_sylva("render", ST, "--method", method, *res, "--frames", "1:2", cwd=sample_copy)
    _one_line_error(proc, needle)
    assert _tree(sample_copy) == before


@pytest.mark.parametrize("name", ["../../../escape", "/tmp/sylva-escape-abs", "a/b", "..", ".hidden"])
def test_asset_names_never_become_paths_outside_the_bake(sample_copy, tmp_path, name):
    _set_asset_name(sample_copy, name)
    outside = {p for p in tmp_path.parent.iterdir()} | set(Path("/").iterdir())
    for argv in (["bake", ST, "--bake-dir", "bk"], ["render", ST, "--res", "32", "18", "-o", "r/f.exr"]):
        proc = run_sylva(*argv, cwd=sample_copy)
        _one_line_error(proc, "/World/Tree assetInfo name", repr(name))
    assert {p for p in tmp_path.parent.iterdir()} | set(Path("/").iterdir()) == outside
    assert not (sample_copy / "bk").exists() and not (sample_copy / "r").exists()
    assert not Path("/tmp/sylva-escape-abs").exists()


def test_product_names_may_not_climb_out_of_the_current_folder(sample_copy):
    stage = Usd.Stage.Open(str(sample_copy / ST))
    product = [p for p in stage.Traverse() if p.GetTypeName() == "RenderProduct"][0]
    product.GetAttribute("productName").Set("../../escaped.####.exr")
    stage.GetRootLayer().Save()
    proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", cwd=sample_copy)
    _one_line_error(proc, f"{product.GetPath()}.productName", "'..'")
    # -o is the user's own choice and may point anywhere
    run_sylva("render", ST, "--method", "volume", "--res", "16", "16", "-o", sample_copy / "x.exr", "-q",
              cwd=sample_copy, check=0)


@pytest.mark.parametrize("case", ["outside", "below"])
def test_legal_but_odd_inputs_render_with_a_note_on_stderr_and_in_the_header(sample_copy, case):
    if case == "below":       # the sun 20 degrees below the horizon, lighting from underneath
        from sylva.scene import authoring

        _set(sample_copy / ST, "/Lights/Sun", "xformOp:transform", authoring.sun_rotation(40.0, -20.0))
        frames, needle = "1", "degrees below the horizon"
    else:
        frames, needle = "500", "outside the stage's time range 1-48"
    proc = run_sylva("render", ST, "--method", "volume", "--frames", frames, "--res", "24", "16",
                     "-o", "o/f.####.exr", cwd=sample_copy, check=0)
    notes = [l for l in proc.stderr.splitlines() if "note:" in l]
    assert len(notes) == 1 and needle in notes[0]
    _, attrs = imageio.read_exr(sample_copy / "o" / f"f.{int(frames):04d}.exr")
    assert needle in attrs["sylva:notes"]


# -- field files --------------------------------------------------------------------------------------------------

def test_a_vti_declaring_a_huge_grid_is_refused_before_vtk_allocates_it(sample_copy):
    vti = sample_copy / "assets/trees/oak/oak.vti"
    data = vti.read_bytes()
    data = re.sub(rb'WholeExtent="[^"]*"', b'WholeExtent="0 2047 0 2047 0 2047"', data, count=1)
    vti.write_bytes(re.sub(rb'Piece Extent="[^"]*"', b'Piece Extent="0 2047 0 2047 0 2047"', data, count=1))
    proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", cwd=sample_copy)
    _one_line_error(proc, "oak.vti", "2048 x 2048 x 2048", "GiB")     # not SIGABRT (std::bad_alloc)


@pytest.mark.parametrize("cut", [0.5, 0.02])
def test_a_truncated_vti_is_one_line_without_vtk_noise(sample_copy, cut):
    vti = sample_copy / "assets/trees/oak/oak.vti"
    data = vti.read_bytes()
    vti.write_bytes(data[:int(len(data) * cut)])
    proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", cwd=sample_copy)
    line = _one_line_error(proc, "oak.vti")
    assert "no point-data array" not in line        # the old, misleading text
    assert "truncated or corrupt" in line or "not a VTK XML image file" in line


# -- caches that heal ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sample's single tree rendered with impostors and --write-emit: a
    bake folder, an emit folder and a frame, to break in copies."""
    root = tmp_path_factory.mktemp("baked")
    shutil.copytree(SAMPLES, root / "s", ignore=shutil.ignore_patterns("render", "bake", "emit"))
    run_sylva("render", root / "s" / ST, "--res", "64", "36", "-o", root / "o/f.####.exr", "--write-emit",
              "-q", check=0)
    return root


def _copy(baked, tmp_path) -> Path:
    dst = tmp_path / "case"
    shutil.copytree(baked, dst)
    return dst


def _render(d: Path, *extra):
    return run_sylva("render", d / "s" / ST, "--res", "64", "36", "-o", d / "o/f.####.exr", "--write-emit",
                     *extra, check=0)


def _frame(d: Path):
    return imageio.read_exr(d / "o/f.0001.exr")[0]


@pytest.mark.parametrize("target,content,said", [
    ("bake/oak/oak.bake.usda", b"", "oak: baked (bake layer unreadable)"),
    ("bake/oak/oak.bake.usda", b"#usda 1.0\n garbage (((\n", "oak: baked (bake layer unreadable)"),
    ("bake/oak/oak.atlas.exr", b"v/1\x01" + b"garbage" * 99, "oak: baked (oak.atlas.exr altered or truncated)"),
    ("bake/oak/oak.shadow.exr", b"", "oak: baked (oak.shadow.exr altered or truncated)"),
    ("bake/single_tree.bake.usda", b"\x00\x01garbage", "oak: up to date"),
    ("emit/single_tree.emit.0001.usda", b"garbage", "oak: up to date"),
    ("emit/single_tree.emit.topology.usda", b"", "oak: up to date"),
    ("emit/single_tree.emit.manifest.usda", b"garbage", "oak: up to date"),
    ("emit/single_tree.emit.usda", b"garbage", "oak: up to date"),
])
def test_a_cache_file_that_does_not_parse_is_rebuilt_and_said_so(baked, tmp_path, target, content, said):
    d = _copy(baked, tmp_path)
    (d / "o" / target).write_bytes(content)
    first = _render(d)
    assert said in first.stderr
    again = _render(d)                   # healed: the next run trusts what the first rebuilt
    assert "oak: up to date" in again.stderr
    for c, v in _frame(d).items():       # the same frame as before anything broke
        np.testing.assert_allclose(v, _frame(baked)[c], atol=1e-6)
    for layer in (d / "o").rglob("*.usda"):
        assert Sdf.Layer.OpenAsAnonymous(str(layer)) is not None, layer
    clips = Usd.Stage.Open(str(d / "o/emit/single_tree.emit.usda"))
    assert clips.GetPrimAtPath("/World/SylvaEmit")


def test_an_unchanged_bake_rewrites_nothing(baked, tmp_path):
    d = _copy(baked, tmp_path)
    before = _tree(d / "o/bake")
    proc = run_sylva("bake", d / "s" / ST, "--res", "64", "36", "--bake-dir", d / "o/bake", check=0)
    assert "oak: up to date" in proc.stdout
    after = _tree(d / "o/bake")
    assert after == before


def test_a_read_only_published_bake_is_used_when_current_and_refused_when_stale(baked, tmp_path):
    if shutil.which("unshare") is None or subprocess.run(
            ["unshare", "--mount", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs `unshare --mount` (root or user namespaces) to mount a read-only bake")
    d = _copy(baked, tmp_path)
    bake = d / "o/bake"

    def render_ro(*extra):
        cmd = (f"mount --bind -o ro {bake} {bake} && exec {sys.executable} -m sylva render {d / 's' / ST} "
               f"--res 64 36 -o {d / 'out/f.####.exr'} --bake-dir {bake} {' '.join(extra)}")
        return subprocess.run(["unshare", "--mount", "sh", "-c", cmd], capture_output=True, text=True)

    before = _tree(bake)
    proc = render_ro()
    assert proc.returncode == 0, proc.stderr
    assert "oak: up to date (read-only)" in proc.stderr
    np.testing.assert_allclose(imageio.read_exr(d / "out/f.0001.exr")[0]["G"], _frame(baked)["G"], atol=1e-6)
    assert _tree(bake) == before
    _set(d / "s" / ST, "/Lights/Sun", "inputs:intensity", 5.0)       # the published bake is now stale
    proc = render_ro()
    _one_line_error(proc, "read-only", "stale (inputs changed)", "writable --bake-dir")


def test_temporaries_of_killed_runs_are_removed_by_the_next_run(baked, tmp_path):
    d = _copy(baked, tmp_path)
    host = files._HOST
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        made = {
            "dead": d / "o" / f".f.0001.sylva-{host}-{dead.pid}-abcd1234.exr",
            "dead_bake": d / "o/bake/oak" / f".oak.atlas.sylva-{host}-{dead.pid}-0123abcd.exr",
            "alive": d / "o" / f".f.0001.sylva-{host}-{sleeper.pid}-abcd1234.exr",
            "other_old": d / "o" / ".f.0001.sylva-otherhost-12-abcd1234.exr",
            "other_new": d / "o" / ".f.0001.sylva-otherhost-13-abcd1234.exr",
            "user_file": d / "o" / ".f.0001.notes.exr",
        }
        for p in made.values():
            p.write_bytes(b"partial")
        two_days = time.time() - 2 * 86400
        os.utime(made["other_old"], (two_days, two_days))
        # the run writes its frame into o/ and, the atlas being stale, re-bakes into bake/oak/
        (d / "o/bake/oak/oak.atlas.exr").write_bytes(b"stale")
        proc = _render(d)
        assert proc.returncode == 0 and "oak: baked" in proc.stderr, proc.stderr
        gone = {k for k, p in made.items() if not p.exists()}
        assert gone == {"dead", "dead_bake", "other_old"}
    finally:
        sleeper.kill()
        sleeper.wait()


def test_sigterm_stops_with_a_message_and_leaves_nothing_half_written(sample_copy):
    out = sample_copy / "o"
    proc = subprocess.Popen([sys.executable, "-m", "sylva", "render", str(sample_copy / ST), "--method", "volume",
                             "--frames", "1:48", "--res", "160", "160", "-o", str(out / "f.####.exr")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not (out / "f.0002.exr").exists() and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err.splitlines()[-1] and "Traceback" not in err
    left = sorted(p.name for p in out.iterdir())
    assert left and not [n for n in left if n.startswith(".")]       # no temporaries
    for p in out.glob("*.exr"):                                       # whatever has a final name is whole
        chans, _ = imageio.read_exr(p)
        assert chans["R"].shape == (160, 160)


def test_sigterm_in_the_light_pass_stops_within_seconds(sample_copy):
    # the forest's light pass is a minute of kernels; it used to be one call, deaf to SIGTERM until done
    out = sample_copy / "o"
    proc = subprocess.Popen([sys.executable, "-m", "sylva", "render", str(sample_copy / "forest.usda"), "--method",
                             "volume", "--res", "32", "18", "-s", "sky_shadows=grid", "-o", str(out / "f.####.exr")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(20)                     # the stage read, the kernels loaded: inside the light pass
    assert proc.poll() is None, proc.communicate()[1]
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    waited = time.perf_counter() - t0
    assert proc.returncode == 143, err
    # seconds, not the minute the pass takes: the light's chunks are about a second each alone, and
    # the parallel pass shares both cores with another test (4.01 s was seen there)
    assert waited < 8.0, f"SIGTERM took {waited:.1f} s"
    assert not out.exists() or not list(out.iterdir())


# -- the cluster's front door -------------------------------------------------------------------------------------

def test_a_scheduler_address_answering_garbage_is_an_input_error(sample_copy):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            try:
                c.sendall(b"HTTP/1.0 200 OK\r\n\r\n" + b"\xff" * 4096)
                c.recv(64)
            except OSError:
                pass
            c.close()

    threading.Thread(target=serve, daemon=True).start()
    try:
        proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", "--scheduler",
                         f"tcp://127.0.0.1:{port}", cwd=sample_copy)
    finally:
        srv.close()
    _one_line_error(proc, f"--scheduler tcp://127.0.0.1:{port}")


def test_a_scheduler_that_accepts_and_never_answers_stops_in_bounded_time(sample_copy):
    srv = socket.socket()          # accepts every connection, never says a word (it used to hang the job for ever)
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    held = []

    def serve():
        while True:
            try:
                held.append(srv.accept()[0])
            except OSError:
                return

    threading.Thread(target=serve, daemon=True).start()
    t0 = time.perf_counter()
    try:
        proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", "--scheduler",
                         f"tcp://127.0.0.1:{port}", cwd=sample_copy, env={"SYLVA_SCHEDULER_TIMEOUT": "3"})
    finally:
        srv.close()
        for c in held:
            c.close()
    _one_line_error(proc, f"--scheduler tcp://127.0.0.1:{port}", "no Dask scheduler answered within 8 s")
    assert time.perf_counter() - t0 < 60
    assert held                    # it did reach the silent peer


def _forest_instancer(sample_copy: Path, edit):
    stage = Usd.Stage.Open(str(sample_copy / "layout" / "forest_layout.usda"))
    edit(stage.GetPrimAtPath("/Forest") or [p for p in stage.Traverse() if p.HasAPI("SylvaForestAPI")][0])
    stage.GetRootLayer().Save()


def _nan_position_at(prim, time_code):
    attr = prim.GetAttribute("positions")
    pts = list(attr.Get())
    attr.Set(pts, 1.0)
    attr.Set(pts, time_code - 1)
    bad = list(pts)
    bad[5] = Gf.Vec3f(float("nan"), 0, 0)
    attr.Set(bad, time_code)


def _zero_scale(prim):
    attr = prim.GetAttribute("scales")
    s = list(attr.Get())
    s[3] = Gf.Vec3f(0, 0, 0)
    attr.Set(s)


@pytest.mark.parametrize("edit, needle", [
    (lambda p: _nan_position_at(p, 3.0), "instance 5 at time 3 has a non-finite"),   # a traceback, frames 1-2 left
    (_zero_scale, "instance 3 at time"),                                            # a traceback
    (lambda p: p.GetAttribute("sylva:forest:octahedralSize").Set(0), "octahedralSize 0"),   # was taken as 9
])
@pytest.mark.parametrize("method", ["volume", "impostor"])
def test_bad_instancer_values_at_any_frame_stop_before_the_first(sample_copy, edit, needle, method):
    if "octahedral" in needle and method == "volume":
        pytest.skip("the bake's grid: the impostor's")
    _forest_instancer(sample_copy, edit)
    before = _tree(sample_copy)
    proc = run_sylva("render", "forest.usda", "--method", method, "--res", "32", "18", "--frames", "1:3",
                     cwd=sample_copy)
    _one_line_error(proc, needle)
    assert _tree(sample_copy) == before


def test_an_output_that_is_a_folder_stops_before_the_first_frame(sample_copy):
    out = sample_copy / "out"
    (out / "f.0002.deep.exr").mkdir(parents=True)          # frame 2's deep file (it used to write frame 1, then fail)
    proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", "--frames", "1:2", "--deep",
                     "-o", out / "f.####.exr", cwd=sample_copy)
    _one_line_error(proc, "f.0002.deep.exr", "is a folder")
    assert sorted(p.name for p in out.iterdir()) == ["f.0002.deep.exr"]


def test_validate_reads_every_time_sample_of_an_instancer(sample_copy):
    def edit(prim):
        attr = prim.GetAttribute("protoIndices")
        idx = list(attr.Get())
        attr.Set(idx, 1.0)
        bad = list(idx)
        bad[7] = 99
        attr.Set(bad, 40.0)
    _forest_instancer(sample_copy, edit)
    proc = run_sylva("validate", "forest.usda", cwd=sample_copy)
    assert proc.returncode != 0
    assert "at time 40" in proc.stdout + proc.stderr and "99" in proc.stdout + proc.stderr


@pytest.mark.parametrize("name, content, argv, needle", [
    ("garbage.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n"
     b"end_header\n" + bytes(range(256)) * 8, [], "garbage.ply: cannot read the mesh"),          # was SIGSEGV
    ("past.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", [], "past.obj"),                      # was a traceback
    ("leaf.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["--voxel", "1e-300"], "--voxel 1e-300"),
])
def test_a_hostile_mesh_file_is_one_line_and_writes_nothing(tmp_path, name, content, argv, needle):
    mesh = tmp_path / name
    mesh.write_bytes(content)
    proc = run_sylva("import-mesh", mesh, "-o", tmp_path / "assets", *argv)
    _one_line_error(proc, needle)
    assert not (tmp_path / "assets").exists()


def test_an_atlas_that_does_not_decode_heals_whatever_its_recorded_hash_says(baked, tmp_path):
    # the atlas is garbage, and its bake layer records the garbage's own hash: every check of
    # records and hashes passes, so only decoding it finds it out (this failed every later run)
    import hashlib

    d = _copy(baked, tmp_path)
    atlas, layer = d / "o/bake/oak/oak.atlas.exr", d / "o/bake/oak/oak.bake.usda"
    old = hashlib.sha256(atlas.read_bytes()).hexdigest()
    atlas.write_bytes(b"v/1\x01" + b"garbage" * 99)
    new = hashlib.sha256(atlas.read_bytes()).hexdigest()
    text = layer.read_text()
    assert old in text
    layer.write_text(text.replace(old, new))
    first = _render(d)
    assert first.returncode == 0, first.stderr
    assert "the bake of 'oak' does not decode" in first.stderr and "baking it again" in first.stderr
    again = _render(d)
    assert again.returncode == 0 and "does not decode" not in again.stderr
    for c, v in _frame(d).items():
        np.testing.assert_allclose(v, _frame(baked)[c], atol=1e-6)


@pytest.mark.parametrize("name, text, needle", [
    ("cycle.usda", '#usda 1.0\n(\n    subLayers = [@./cycle.usda@]\n)\ndef "A" (\n    references = @./missing.usda@\n)\n{\n}\n',
     "does not compose"),
    ("selfref.usda", '#usda 1.0\ndef "A" (\n    references = @./selfref.usda@</A>\n)\n{\n}\n', "does not compose"),
    ("garbage.usdc", "PXR-USDC\x00\x01garbage", "cannot open stage"),
])
def test_a_stage_that_does_not_compose_is_one_line_without_usd_s_diagnostics(tmp_path, name, text, needle):
    (tmp_path / name).write_bytes(text.encode("latin-1"))
    before = _tree(tmp_path)
    proc = run_sylva("render", tmp_path / name, "--method", "volume", "-o", tmp_path / "out/f.####.exr", cwd=tmp_path)
    line = _one_line_error(proc, name, needle)
    assert "Warning:" not in proc.stderr and ".cpp" not in line
    assert _tree(tmp_path) == before and not (tmp_path / "out").exists()


def test_a_garbage_plug_info_on_the_plugin_path_is_one_line(sample_copy, tmp_path):
    (tmp_path / "plug").mkdir()
    (tmp_path / "plug" / "plugInfo.json").write_text("{ garbage")
    before = _tree(sample_copy)
    proc = run_sylva("render", ST, "--method", "volume", "--res", "16", "16", cwd=sample_copy,
                     env={"PXR_PLUGINPATH_NAME": str(tmp_path / "plug")})
    _one_line_error(proc, "plugInfo.json", "PXR_PLUGINPATH_NAME")
    assert _tree(sample_copy) == before
