"""The suite's `run_sylva` runs the CLI in the test's own process (conftest):
what it returns must be what the `sylva` command in a fresh interpreter gives
(exit code, messages, files), also when the test holds a stage open whose
files it edited, saved or not."""
import numpy as np
from pxr import Usd, UsdLux

from sylva.io import imageio
from conftest import SAMPLES, run_sylva

ST = SAMPLES / "single_tree.usda"


def _both(*args, tmp_path, name):
    """(in-process result, fresh-interpreter result), each writing under its own folder."""
    here = run_sylva(*args, "-o", tmp_path / name / "in" / "f.####.exr")
    fresh = run_sylva(*args, "-o", tmp_path / name / "fresh" / "f.####.exr", fresh=True)
    return here, fresh


def _rgb(path):
    ch, _ = imageio.read_exr(path)
    return np.stack([ch[c] for c in "RGB"], -1)


def test_a_render_in_process_is_the_command_s(tmp_path):
    here, fresh = _both("render", ST, "--method", "volume", "--res", 16, 16, "-q", tmp_path=tmp_path, name="ok")
    assert here.returncode == fresh.returncode == 0, here.stderr + fresh.stderr
    assert here.stdout.replace("/in/", "/x/") == fresh.stdout.replace("/fresh/", "/x/")
    np.testing.assert_array_equal(_rgb(tmp_path / "ok" / "in" / "f.0001.exr"),
                                  _rgb(tmp_path / "ok" / "fresh" / "f.0001.exr"))


def test_bad_input_and_bad_options_exit_as_the_command_does(tmp_path):
    for name, args in (("missing", ("render", tmp_path / "nope.usda")),
                       ("option", ("render", ST, "--res", "x", "16")),
                       ("frames", ("render", ST, "--frames", "x"))):
        here, fresh = _both(*args, tmp_path=tmp_path, name=name)
        assert here.returncode == fresh.returncode == 2, (name, here.returncode, fresh.returncode)
        assert here.stderr.replace("/in/", "/x/") == fresh.stderr.replace("/fresh/", "/x/"), name
        assert here.stderr.strip(), name


def test_a_stage_the_test_holds_open_renders_as_its_file_says(tmp_path):
    """The test opens the stage, then edits its file (the sun off); the run
    here must read the file, not the copy USD keeps open. With an edit to the
    open stage not saved, the run reads the file too (a fresh interpreter)."""
    path = tmp_path / "s.usda"
    path.write_text(ST.read_text().replace("@./", f"@{SAMPLES}/"))
    held = Usd.Stage.Open(str(path))
    lit = run_sylva("render", path, "--method", "volume", "--res", 16, 16, "-q", "-o", tmp_path / "lit" / "f.####.exr",
                    check=0)
    assert lit.returncode == 0
    sun = next(p for p in held.Traverse() if p.IsA(UsdLux.DistantLight))
    text = path.read_text()
    assert text.count("float inputs:intensity = 10\n") == 1
    path.write_text(text.replace("float inputs:intensity = 10\n", "float inputs:intensity = 0\n"))   # the sun off
    run_sylva("render", path, "--method", "volume", "--res", 16, 16, "-q", "-o",
              tmp_path / "dark" / "f.####.exr", check=0)
    a, b = _rgb(tmp_path / "lit" / "f.0001.exr"), _rgb(tmp_path / "dark" / "f.0001.exr")
    assert b.mean() < 0.8 * a.mean()           # the sun went off in the file: the frame is darker
    # an unsaved edit on the held stage (the sun back on) is not what the file says
    held.Reload()
    UsdLux.DistantLight(held.GetPrimAtPath(sun.GetPath())).GetIntensityAttr().Set(50.0)
    again = run_sylva("render", path, "--method", "volume", "--res", 16, 16, "-q", "-o",
                      tmp_path / "again" / "f.####.exr", check=0)
    assert again.returncode == 0
    np.testing.assert_array_equal(_rgb(tmp_path / "again" / "f.0001.exr"), b)
    # and the test's own edit is still there, as a separate process would leave it
    assert UsdLux.DistantLight(held.GetPrimAtPath(sun.GetPath())).GetIntensityAttr().Get() == 50.0
