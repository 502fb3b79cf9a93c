"""A studio's delegate, written only against the delegate contract (sylva/delegate.py),
renders a shot through `sylva render` as the built-in ones do: its declared settings
checked and resolved (-s, --quality, render options it does not take), a session
opened once for the job, every frame through it, its notes and header entries in the
EXR, the session closed."""
import json
import textwrap

import numpy as np
import pytest

from conftest import SAMPLES, run_sylva
from sylva.io import imageio

STUDIO = '''
import numpy as np

from sylva.delegate import Setting, Settings
from sylva.errors import InputError

SETTINGS = Settings("studio-eye", [
    Setting("gain", 1.0, "colour = gain x the camera's position", low=0.0),
    Setting("channel", "all", "which channels carry it", choices=("all", "red")),
], presets={"bright": {"gain": 2.0}})


def check(job, scene):
    if job.deep:
        raise InputError("--deep: the studio-eye delegate makes no deep samples")


class Session:
    def __init__(self, job):
        self.job, self.frames = job, []
        job.say(f"studio-eye: opened for {len(job.frames)} frame(s)")

    def render(self, frame, progress=None):
        scene = self.job.read_scene(frame)
        cam = scene.camera
        colour = np.zeros((cam.height, cam.width, 3), np.float32)
        pos = np.asarray(cam.position, np.float32) * self.job.settings["gain"]
        colour[...] = pos if self.job.settings["channel"] == "all" else (pos[0], 0.0, 0.0)
        self.frames.append(frame)
        if progress is not None:
            progress(1.0)
        return {"color": colour, "alpha": np.ones((cam.height, cam.width), np.float32),
                "depth": np.full((cam.height, cam.width), float(frame), np.float32),
                "stats": {"render_seconds": 0.0, "frames_so_far": len(self.frames)},
                "notes": ("studio-eye draws no trees",), "header": {"studioEye": "v1"}, "scene": scene}

    def close(self):
        self.job.say(f"studio-eye: closed after frames {','.join(f'{f:g}' for f in self.frames)}")


def open(job):
    return Session(job)
'''


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    folder = tmp_path_factory.mktemp("studio") / "studio_eye"
    folder.mkdir()
    (folder / "plugInfo.json").write_text(json.dumps({"Plugins": [{
        "Type": "python", "Name": "studio_eye", "Root": ".",
        "Info": {"SylvaPlugins": [{"name": "studio-eye", "kind": "delegate",
                                   "doc": "The camera's position as a colour."}]}}]}))
    (folder / "studio_eye.py").write_text(textwrap.dedent(STUDIO))
    return {"PXR_PLUGINPATH_NAME": str(folder)}


def _camera_positions(stage_path, camera_path, frames):
    """The camera's world position at each frame, read with USD itself."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(stage_path))
    cam = UsdGeom.Xformable(stage.GetPrimAtPath(camera_path))
    return [np.array(cam.ComputeLocalToWorldTransform(Usd.TimeCode(f)).ExtractTranslation()) for f in frames]


def test_a_studio_delegate_renders_the_shot_through_the_contract(studio, tmp_path):
    stage = SAMPLES / "forest.usda"
    proc = run_sylva("render", stage, "--method", "studio-eye", "--frames", "1:6", "--res", 16, 9, "-q",
                     "--quality", "bright", "-s", "channel=all", "-o", tmp_path / "f.####.exr", env=studio, check=0)
    err = proc.stderr.splitlines()
    assert "studio-eye: opened for 6 frame(s)" in err                      # one session for the job
    assert "studio-eye: closed after frames 1,2,3,4,5,6" in err            # every frame, in order, then closed
    assert sum("note: studio-eye draws no trees" in line for line in err) == 1   # a note once, not a frame
    chans, attrs = imageio.read_exr(tmp_path / "f.0001.exr")
    camera = attrs["sylva:camera"]
    want = _camera_positions(stage, camera, range(1, 7))
    assert np.ptp(np.array(want), axis=0).max() > 1.0                     # the camera moves over the shot
    for k, f in enumerate(range(1, 7)):
        chans, attrs = imageio.read_exr(tmp_path / f"f.{f:04d}.exr")
        np.testing.assert_allclose(chans["R"], 2.0 * want[k][0], rtol=1e-5)    # --quality bright: gain 2
        np.testing.assert_allclose(chans["B"], 2.0 * want[k][2], rtol=1e-5, atol=1e-5)
        assert np.all(chans["Z"] == f)
        assert attrs["sylva:method"] == "studio-eye" and attrs["sylva:studioEye"] == "v1"
        assert json.loads(attrs["sylva:delegateSettings"]) == {"gain": 2.0, "channel": "all"}
        assert json.loads(attrs["sylva:counts"])["frames_so_far"] == k + 1
        assert "studio-eye draws no trees" in json.loads(attrs["sylva:notes"])


@pytest.mark.parametrize("args, message", [
    (["-s", "gain=-1"], "-s gain=-1: a finite number from 0"),
    (["-s", "channel=green"], "-s channel='green': one of all, red"),
    (["-s", "lod=2"], "-s lod: not a setting of the studio-eye delegate; known: gain, channel"),
    (["--lod-target", "2"], "--lod-target 2: not an option of the studio-eye method"),
    (["--quality", "final"], "--quality final: not a preset of the studio-eye method; known: bright"),
    (["--deep"], "--deep: the studio-eye delegate makes no deep samples"),
])
def test_a_studio_delegates_settings_are_checked_before_any_work(studio, tmp_path, args, message):
    out = tmp_path / "out"
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--method", "studio-eye", "--res", 8, 8, "-q", *args,
                     "-o", out / "f.####.exr", env=studio)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "opened" not in proc.stderr and not list(out.glob("*.exr"))


def test_sylva_plugins_prints_a_delegates_declared_settings(studio):
    proc = run_sylva("plugins", "studio-eye", env=studio, check=0)
    rows = proc.stdout.splitlines()
    assert rows[0].split()[:3] == ["SETTING", "DEFAULT", "TAKES"]
    assert rows[1].split()[:2] == ["gain", "1"] and "the camera's position" in rows[1]
    assert rows[2].split()[:2] == ["channel", "'all'"] and "one of all, red" in rows[2]
    assert rows[-1] == "--quality bright: gain=2"
