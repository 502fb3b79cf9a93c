"""The auto method: per tree and frame the cheapest form the error budget allows (method/auto.py).

Each test checks against something the auto code does not compute itself: the
reference and impostor renders of the same stage, the "over" operator of the
two forms rendered apart, measured errors of cases the model was not fitted
on, and the reference's own change between two frames.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers_stages import box_asset, stage_with_volumes
from sylva.io import imageio
from sylva.method import auto
from sylva.tools import metrics
from conftest import run_sylva, SAMPLES

HELD_OUT_FRAME_REL = 0.2      # the fit's held-out frames beyond two radii: mean relative error 0.10, max 0.30
HELD_OUT_CASE_ABS = 0.015     # the fit's held-out tree cases: mean absolute error 0.0044, max 0.0076


def _rgb(path):
    ch, attrs = imageio.read_exr(path)
    return np.stack([ch[c] for c in "RGB"], -1), ch["A"], attrs


def _render(tmp_path, stage, name, *extra):
    run_sylva("render", stage, "-q", "-o", tmp_path / name / "f.####.exr", *extra, check=0)
    return tmp_path / name


# --- the choice (no rendering) ---------------------------------------------------------------------------------

class _Cam:
    """A pinhole camera record at the origin looking down -Z."""
    def __init__(self, width=640, height=360, focal=35.0, aperture=36.0):
        self.to_world = np.eye(4)
        self.focal_length, self.h_aperture, self.v_aperture = focal, aperture, aperture * height / width
        self.h_offset = self.v_offset = 0.0
        self.width, self.height, self.orthographic = width, height, False
        self.near, self.far = 0.1, 1e4


def test_footprint_is_the_projected_disc():
    # a sphere of radius 1 at distance 10 straight ahead: its silhouette's angular
    # radius is asin(1/10), so its radius in pixels is f_px tan(asin(0.1))
    cam = _Cam()
    share, r_px, d = auto.footprint(cam, np.array([[0.0, 0.0, -10.0]]), np.array([1.0]))
    f_px = 35.0 / 36.0 * 640
    expect = f_px * math.tan(math.asin(0.1))
    assert r_px[0] == pytest.approx(expect, rel=1e-9)
    assert share[0] == pytest.approx(math.pi * expect ** 2 / (640 * 360), rel=1e-9)
    assert d[0] == pytest.approx(10.0)
    # behind the camera: no share; around the eye: the whole screen
    share, _, _ = auto.footprint(cam, np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -0.5]]), np.array([1.0, 1.0]))
    assert share[0] == 0.0 and share[1] == 1.0


def _model(**kw):
    base = dict(a=(0.05, 0.07, 0.1), b=0.4, p=1.5, g=0.01, volume_cost=20.0, v=0.0)
    base.update(kw)
    return auto.ErrorModel(**base)


def _row_of_trees(n=12):
    centre = np.array([[0.0, 0.0, -(4.0 + 6.0 * i)] for i in range(n)])
    return centre, np.ones(n)


def test_budgets_order_the_forms():
    cam = _Cam()
    centre, radius = _row_of_trees()
    vis = np.ones(len(radius), bool)
    inside = np.zeros(len(radius), bool)
    m = _model()
    cheap = auto.choose(m, cam, centre, radius, vis, inside, math.inf)
    assert not cheap.volume.any() and (cheap.coarser[cheap.impostor != 0] == auto.LEVELS - 1).all()
    zero = auto.choose(m, cam, centre, radius, vis, inside, 0.0)
    assert zero.reference
    # between: within the budget, and the volumes are the nearest trees (the most error per pixel)
    mid = auto.choose(m, cam, centre, radius, vis, inside, 0.04)
    assert not mid.reference and mid.predicted <= 0.04 + 1e-12
    vol = np.flatnonzero(mid.volume)
    assert len(vol) and vol.max() < len(radius) - 1 and (np.diff(vol) == 1).all() and vol[0] == 0


def test_owned_share_counts_overlapping_discs_once():
    # two discs of radius 60 px, 80 px apart, the right one nearer: the far one owns its area
    # less the lens where they overlap (closed form), the near one its whole area
    cam = _Cam(width=640, height=360)
    f_px = 35.0 / 36.0 * 640
    r_px, sep = 60.0, 80.0
    depth_near, depth_far = 20.0, 40.0
    # a sphere at depth z with projected radius r: R / sqrt(z^2 + ... ) = r / f_px, so R = z r / sqrt(f^2 + r^2)
    rad = lambda z: z * r_px / math.sqrt(f_px ** 2 + r_px ** 2)   # noqa: E731
    x_near, x_far = sep / 2 / f_px * depth_near, -sep / 2 / f_px * depth_far
    centre = np.array([[x_near, 0.0, -depth_near], [x_far, 0.0, -depth_far]])
    # the sphere's centre is where its disc's centre projects to only to first order: keep
    # the discs small against the distance, and the tolerance to the grid's cell
    radius = np.array([rad(math.hypot(depth_near, x_near)), rad(math.hypot(depth_far, x_far))])
    owned = auto.owned_share(cam, centre, radius, np.ones(2, bool), columns=640)
    lens = 2 * r_px ** 2 * math.acos(sep / (2 * r_px)) - sep / 2 * math.sqrt(4 * r_px ** 2 - sep ** 2)
    total = 640 * 360
    assert owned[0] * total == pytest.approx(math.pi * r_px ** 2, rel=0.03)
    assert owned[1] * total == pytest.approx(math.pi * r_px ** 2 - lens, rel=0.03)
    # a sphere around the eye (nearer than every disc, but no disc of its own) takes only
    # what the discs leave: the far disc keeps its whole area, the sphere the rest of the screen
    around = auto.owned_share(cam, np.vstack([centre[1:], [[0.0, 0.0, -0.5]]]), np.array([radius[1], 1.0]),
                              np.ones(2, bool), columns=640)
    assert around[0] * total == pytest.approx(math.pi * r_px ** 2, rel=0.03)
    assert around.sum() == pytest.approx(1.0)


def test_view_offset_is_the_distance_to_the_nearest_baked_direction():
    # a tree turned by 10 degrees about z, seen from azimuth 25 (world) at elevation 0: in its own
    # frame the view is at azimuth 15, half a 30-degree cell from a node; elevation 0 is 0 cells
    # from a 30-degree grid's row (rows from -90)
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    to_world = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    w2l = np.linalg.inv(to_world)[None]
    eye = np.array([math.cos(math.radians(25)), math.sin(math.radians(25)), 0.0]) * 50
    w = auto.view_offset(w2l, np.zeros((1, 3)), eye, [[30.0, 30.0]])
    assert w[0] == pytest.approx(0.5, abs=1e-9)
    eye = np.array([math.cos(math.radians(10)), math.sin(math.radians(10)), math.tan(math.radians(15))]) * 50
    w = auto.view_offset(w2l, np.zeros((1, 3)), eye, [[30.0, 30.0]])
    assert w[0] == pytest.approx(0.5, abs=1e-6)        # on an azimuth node, half a cell in elevation


def test_a_volume_tree_keeps_its_form_within_the_hysteresis():
    cam = _Cam()
    centre, radius = _row_of_trees()
    vis, inside = np.ones(len(radius), bool), np.zeros(len(radius), bool)
    m = _model()
    budgets = np.linspace(0.002, 0.3, 600)
    n_vol = [auto.choose(m, cam, centre, radius, vis, inside, b).volume.sum() for b in budgets]
    last = max(i for i, n in enumerate(n_vol) if n > 0)       # the loosest budget that still asks for a volume
    first = auto.choose(m, cam, centre, radius, vis, inside, budgets[last])
    # a budget a little looser: without the frame before no tree is a volume, with it the tree stays
    fresh = auto.choose(m, cam, centre, radius, vis, inside, budgets[last + 1])
    kept = auto.choose(m, cam, centre, radius, vis, inside, budgets[last + 1], previous=first.state)
    assert fresh.volume.sum() == 0 and kept.volume.sum() == first.volume.sum() > 0
    # but only within the hysteresis: a budget over 1.25 times the error that made it switch lets it go
    loose = 1.3 * budgets[last + 1]
    assert auto.choose(m, cam, centre, radius, vis, inside, loose, previous=first.state).volume.sum() == 0


def test_the_camera_inside_a_tree_makes_it_a_volume():
    cam = _Cam()
    centre, radius = _row_of_trees(3)
    inside = np.array([True, False, False])
    f = auto.choose(_model(), cam, centre, radius, np.ones(3, bool), inside, math.inf)
    assert f.volume[0] and not f.volume[1:].any()


def test_bad_auto_input_stops_before_any_work(tmp_path):
    out = tmp_path / "o" / "f.####.exr"
    for extra, names in ((("--error-budget", "-1"), "--error-budget"),
                         (("--error-budget", "nan"), "--error-budget"),
                         (("--impostor-mode", "paper"), "blend mode")):
        proc = run_sylva("render", SAMPLES / "forest.usda", "--method", "auto", *extra, "-o", out, "--frames", "1")
        assert proc.returncode == 2, proc.stderr
        assert names in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "o" / "bake").exists() and not list((tmp_path / "o").glob("*.exr"))
    # a forest whose errorBudget is negative names the attribute
    over = tmp_path / "over.usda"
    over.write_text(f"""#usda 1.0
(
    subLayers = [@{SAMPLES / 'forest.usda'}@]
    startTimeCode = 1
    endTimeCode = 120
    upAxis = "Z"
    renderSettingsPrimPath = "/Render/Settings"
)
over "World"
{{
    over "Forest"
    {{
        float sylva:forest:errorBudget = -0.5
    }}
}}
""")
    proc = run_sylva("render", over, "--method", "auto", "-o", out, "--frames", "1")
    assert proc.returncode == 2 and "sylva:forest:errorBudget" in proc.stderr, proc.stderr


def test_an_error_model_that_does_not_read_is_named(tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text('{"a": [0.1, 0.2]')
    with pytest.raises(Exception) as err:
        auto.ErrorModel.load(bad)
    assert str(bad) in str(err.value)


# --- rendering ------------------------------------------------------------------------------------------------

def _two_boxes(tmp_path, front_first=True):
    """Two grey boxes on one line of sight, 6 and 14 units away, lit from above,
    black sky, no ground: the one in front partly hides the one behind."""
    path_a, dims = box_asset(tmp_path, "a", n=9, value=1.2, color=(0.8, 0.3, 0.2))
    path_b, _ = box_asset(tmp_path, "b", n=9, value=1.2, color=(0.2, 0.5, 0.8))
    from pxr import Gf

    near = Gf.Matrix4d().SetTranslate(Gf.Vec3d(5.0, 0.3, 0.0))
    far = Gf.Matrix4d().SetTranslate(Gf.Vec3d(-3.0, -0.6, 0.0))
    stage = stage_with_volumes(tmp_path, [(path_a, dims, near), (path_b, dims, far)], eye=(12.0, 1.0, 1.0),
                               target=(0.0, 0.0, 1.0), sun=(0.0, 0.0, 1.0), sun_intensity=3.0, res=(96, 96),
                               aperture=24.0, focal=35.0)
    out = tmp_path / "two.usda"
    stage.GetRootLayer().Export(str(out))
    return out


class _Fixed(auto.Request):
    """A request whose forms are given (which tree is a volume), to render the two forms in every order."""
    def __init__(self, volume):
        super().__init__(math.inf, _model())
        self.volume = np.asarray(volume, bool)

    def choose(self, cam, centre, radius, visible, inside, offset=None):
        n = len(self.volume)
        return auto.Forms((~self.volume).astype(np.uint8), np.zeros(n, np.int64), self.volume.copy(), 0.0)


def _shot_render(tmp_path, stage, request):
    from sylva.jobs.render import RenderJob, check_job, delegate_job
    from sylva.plugins.impostor import session

    job = RenderJob(stage=str(stage), frames="0", output=str(tmp_path / "x" / "f.####.exr"), method="impostor")
    st, frames, method, out_dir = check_job(job)
    djob = delegate_job(job, st, frames, method, out_dir)
    djob.say = lambda m: None
    bake_dir, _ = session.bake(djob, djob.say)
    shot = session.shot_of(djob, bake_dir)
    shot._auto_of = lambda scene: request
    aovs, _ = shot.render(0.0)
    return aovs


def _alone(tmp_path, stage, keep: int, method: str):
    """The stage with only tree `keep` (the other's prim deactivated), rendered by `method`."""
    from pxr import Sdf

    # an anonymous copy: Usd.Stage.Open would hand back the registry's layer of
    # `stage` if anything still held it (the shot rendered before), and the edit
    # made for one tree would stay in it for the other
    layer = Sdf.Layer.OpenAsAnonymous(str(stage))
    layer.GetPrimAtPath(f"/World/V{1 - keep}").active = False
    path = tmp_path / f"alone{keep}{method}.usda"
    layer.Export(str(path))
    folder = _render(tmp_path, path, f"alone{keep}{method}", "--method", method, "--frames", "0")
    rgb, a, _ = _rgb(folder / "f.0000.exr")
    return rgb, a


@pytest.mark.parametrize("volume_tree", [0, 1])
def test_volume_and_impostor_trees_composite_by_depth(tmp_path, volume_tree):
    # with the sun straight above and the boxes side by side along the view, neither
    # shadows the other: the frame is the front tree "over" the back one, each
    # rendered alone in its own form (tree 0 is in front)
    stage = _two_boxes(tmp_path)
    aovs = _shot_render(tmp_path, stage, _Fixed([volume_tree == 0, volume_tree == 1]))
    front = _alone(tmp_path, stage, 0, "volume" if volume_tree == 0 else "impostor")
    back = _alone(tmp_path, stage, 1, "volume" if volume_tree == 1 else "impostor")
    over = front[0] + (1.0 - front[1])[..., None] * back[0]
    both = (front[1] > 0.05) & (back[1] > 0.05)
    assert both.sum() > 100          # the boxes overlap on screen
    err = np.abs(aovs["color"] - over)
    print("over, max and mean where both", float(err.max()), float(err[both].mean()))
    assert err.max() < 2e-3
    # the other order is far from it where both are seen
    under = back[0] + (1.0 - back[1])[..., None] * front[0]
    assert np.abs(aovs["color"] - under)[both].mean() > 20 * max(float(err[both].mean()), 1e-5)


@pytest.fixture(scope="module")
def forest80(tmp_path_factory, shot_bake_master):
    """Frame 80 of the sample forest at 160x90 (it passes within a bounding radius of
    trees), rendered once a method and settings for this module's tests, all from one
    bake (a copy of the suite's bake of the shot): a bake of the forest and a converged
    reference of it were each most of a test's time."""
    import shutil

    root = tmp_path_factory.mktemp("forest80")
    shutil.copytree(shot_bake_master, root / "bake")
    done = {}

    def render(*extra):
        if extra not in done:
            done[extra] = _render(root, SAMPLES / "forest.usda", f"r{len(done)}", "--frames", "80", "--res", "160",
                                  "90", "--bake-dir", root / "bake", *extra) / "f.0080.exr"
        return done[extra]
    return render


@pytest.mark.slow
def test_zero_budget_is_the_reference_and_an_infinite_one_the_cheapest_impostor(forest80):
    a, _, _ = _rgb(forest80("--method", "volume"))
    b, _, attrs = _rgb(forest80("--method", "auto", "--error-budget", "0"))
    assert np.abs(a - b).max() <= 1e-4
    a, _, _ = _rgb(forest80("--method", "impostor", "--lod-target", "0.25"))
    b, _, attrs = _rgb(forest80("--method", "auto", "--error-budget", "inf"))
    meta = json.loads(attrs["sylva:auto"])
    assert meta["auto_volume"] == 0 and meta["auto_culled"] == 0    # no tree of the sample is below a pixel
    assert np.abs(a - b).max() <= 1e-4


@pytest.mark.slow
def test_auto_between_is_closer_to_the_reference_than_the_impostor(forest80):
    # at a budget below the impostor's predicted error the near trees become volumes and
    # the frame comes closer to the reference
    r, _, _ = _rgb(forest80("--method", "volume"))
    i, _, _ = _rgb(forest80("--method", "impostor"))
    m, _, attrs = _rgb(forest80("--method", "auto", "--error-budget", "0.05"))
    meta = json.loads(attrs["sylva:auto"])
    print("auto at 0.05", meta, "impostor FLIP", metrics.flip(i, r), "auto FLIP", metrics.flip(m, r))
    assert meta["auto_volume"] > 0
    assert metrics.flip(m, r) < metrics.flip(i, r)


def _approach_stage(tmp_path, distances, res=(320, 180)):
    """The sample oak seen by the forest's lens from a camera coming closer, a frame a distance
    (in bounding radii), at elevation 12 degrees, on a ground under the sample's sun and sky."""
    import sys

    sys.path.insert(0, str(SAMPLES.parent / "benchmarks"))
    from error_model import SINGLE, case_stage
    from sylva.method.viewblend import instance_spheres
    from sylva.scene import scene_index

    _, c, r = instance_spheres(scene_index.read_scene(scene_index.open_stage(str(SINGLE)), 1))
    return case_stage(tmp_path, [(d, 5.0, 12.0) for d in distances], c[0], float(r[0]), res), c[0], float(r[0])


@pytest.mark.slow
def test_a_tree_switching_form_does_not_pop(tmp_path):
    # two consecutive frames, the camera a little closer in the second; the budget sits between
    # the impostor's predicted errors of the two, so the tree is an impostor, then a volume
    from sylva.scene import scene_index

    stage, centre, radius = _approach_stage(tmp_path, (2.9, 2.7))
    cams = scene_index.read_cameras(scene_index.open_stage(str(stage)), [1.0, 2.0], resolution=(320, 180))
    model = auto.ErrorModel.load()
    pred = []
    for cam in cams:      # the frame's predicted error with the tree an impostor at the LOD target
        one = np.ones(1, bool)
        share = auto.owned_share(cam, centre[None], np.array([radius]), one)
        _, _, d = auto.footprint(cam, centre[None], np.array([radius]))
        pred.append(model.g * (1 - share[0]) + model.crowd * share[0] * float(model.tree_error(d, 0, 0.3)[0]))
    assert pred[1] > pred[0]
    budget = 0.5 * (pred[0] + pred[1])
    res = ("--res", "320", "180", "--frames", "1:2", "--bake-dir", tmp_path / "bake")
    ref = _render(tmp_path, stage, "ref", "--method", "volume", *res)
    imp = _render(tmp_path, stage, "imp", "--method", "impostor", *res)
    mix = _render(tmp_path, stage, "auto", "--method", "auto", "--error-budget", f"{budget:.6f}", *res)
    img = {k: [_rgb(f / f"f.{n:04d}.exr") for n in (1, 2)] for k, f in (("ref", ref), ("imp", imp), ("auto", mix))}
    forms = [json.loads(x[2]["sylva:auto"])["auto_volume"] for x in img["auto"]]
    assert forms == [0, 1], forms
    change = {k: float(np.abs(v[1][0] - v[0][0]).mean()) for k, v in img.items()}
    pop_auto, pop_imp = change["auto"] - change["ref"], change["imp"] - change["ref"]
    err = float(np.abs(img["imp"][1][0] - img["ref"][1][0]).mean())
    print("popping: auto", pop_auto, "impostor", pop_imp, "impostor's mean abs error", err, "forms", forms)
    # the switch adds at most what the forest benchmark's blend impostor shows a frame (|popping|
    # 0.002) two and a half times over, and less than the impostor's own error it removes
    assert abs(pop_auto) <= 0.005 and abs(pop_auto) < err


def test_the_error_model_predicts_forest_frames_it_was_not_fitted_on():
    # the forest benchmark measured the blend impostor's FLIP against the reference frame by frame
    # (benchmarks/results/forest.json); the model was fitted on the shot's first frames only: on the
    # others its prediction, made here from the frames' cameras and trees, must be near what was measured
    from sylva.method.viewblend import instance_spheres
    from sylva.scene import scene_index

    forest = json.loads((SAMPLES.parent / "benchmarks" / "results" / "forest.json").read_text())
    model = auto.ErrorModel.load()
    fitted = set(model.fitted["fit_frames"])
    measured = {float(x["frame"]): x["flip"] for run in ("spread", "shot")
                for x in forest["measured"][run]["blend-1"]["rows"] if x["frame"] not in fitted}
    assert len(measured) >= 6
    stage = scene_index.open_stage(str(SAMPLES / "forest.usda"))
    _, centre, radius = instance_spheres(scene_index.read_scene(stage, 1))
    scene = scene_index.read_scene(stage, 1)
    w2l = np.linalg.inv(scene.instances.to_world)
    steps = np.tile([scene.forest["azimuthStep"], scene.forest["elevationStep"]], (len(radius), 1))
    far, near = [], []
    for frame, cam in zip(sorted(measured), scene_index.read_cameras(stage, sorted(measured))):
        visible = auto.visible_spheres(cam, centre, radius)
        share = auto.owned_share(cam, centre, radius, visible)
        _, _, d = auto.footprint(cam, centre, radius)
        w = auto.view_offset(w2l, centre, cam.position, steps)
        pred = model.g * (1 - share.sum()) + model.crowd * float((share * model.tree_error(d, 0, w)).sum())
        (near if (d[visible] < 2.0).any() else far).append((frame, pred, measured[frame]))
    print("held-out frames (frame, predicted, measured): far", far, "near", near)
    # in the impostor's range (every tree beyond two radii) the prediction is close; with a tree nearer
    # (the paper's blur case, where the model extrapolates) it errs on the safe side: never below
    rel = [abs(p - m) / m for _, p, m in far]
    assert len(far) >= 6 and np.mean(rel) < HELD_OUT_FRAME_REL and max(rel) < 2 * HELD_OUT_FRAME_REL, far
    assert all(p >= m for _, p, m in near), near


@pytest.mark.slow
def test_the_error_model_predicts_a_tree_case_it_was_not_fitted_on(tmp_path):
    # a view of the oak at a distance, azimuth and elevation the fit did not see, rendered here
    # with the reference and the impostor at 1280x720 (the fit's resolution)
    import sys

    sys.path.insert(0, str(SAMPLES.parent / "benchmarks"))
    from error_model import disc_mask, flip_map
    from sylva.scene import scene_index

    stage, centre, radius = _approach_stage(tmp_path, (9.0,), res=(1280, 720))
    res = ("--res", "1280", "720", "--frames", "1", "--bake-dir", tmp_path / "bake")
    ref = _rgb(_render(tmp_path, stage, "ref", "--method", "volume", *res) / "f.0001.exr")[0]
    imp = _rgb(_render(tmp_path, stage, "imp", "--method", "impostor", *res) / "f.0001.exr")[0]
    cam = scene_index.read_cameras(scene_index.open_stage(str(stage)), [1.0], resolution=(1280, 720))[0]
    disc = disc_mask(cam, centre, radius)
    measured = float(flip_map(imp, ref)[disc].mean())
    _, _, d = auto.footprint(cam, centre[None], np.array([radius]))
    predicted = float(auto.ErrorModel.load().tree_error(d, 0)[0])
    print("held-out tree case: measured", measured, "predicted", predicted)
    assert abs(predicted - measured) < HELD_OUT_CASE_ABS


# --- the bake for the auto method ---------------------------------------------------------------------------------

def _explain(tmp_path, stage, *extra):
    """Per tree of `sylva bake --explain`: (directions, finest texel)."""
    proc = run_sylva("bake", stage, "--explain", "--bake-dir", tmp_path / "explain", *extra, check=0)
    out = {}
    for line in proc.stdout.splitlines():
        if " directions; tile " in line and not line.startswith(" "):
            name = line.split(":", 1)[0]
            dirs = int(line.split(" of ")[0].rsplit(";", 1)[1].strip())
            out[name] = (dirs, float(line.split("finest texel ")[1].split(" ")[0]))
    assert out, proc.stdout
    return out


def test_the_auto_bake_holds_what_its_budget_can_ask_for(tmp_path, sample_copy):
    # an infinite budget draws every tree at a quarter of the LOD target (the cheapest
    # impostor): its bake asks for no more than the impostor method's at lodTarget 0.25 (less
    # only where auto draws a volume: the camera in a tree's box); a zero budget makes every
    # frame the reference's: nothing to bake; the default budget asks for no more than the
    # impostor method at the forest's LOD target
    stage = sample_copy / "forest.usda"
    quarter = tmp_path / "quarter.usda"
    quarter.write_text(f"""#usda 1.0
(
    subLayers = [@{stage}@]
    startTimeCode = 1
    endTimeCode = 120
    upAxis = "Z"
)
over "World"
{{
    over "Forest"
    {{
        float sylva:forest:lodTarget = 0.25
    }}
}}
""")
    full = _explain(tmp_path, stage, "--method", "impostor")
    cheap = _explain(tmp_path, quarter, "--method", "impostor")
    inf = _explain(tmp_path, stage, "--method", "auto", "--error-budget", "inf")
    zero = _explain(tmp_path, stage, "--method", "auto", "--error-budget", "0")
    default = _explain(tmp_path, stage, "--method", "auto")
    assert set(inf) == set(cheap) == set(full) == set(zero) == set(default)
    for t in full:
        assert inf[t][0] <= cheap[t][0] and inf[t][1] >= cheap[t][1] * (1 - 1e-3), (t, inf[t], cheap[t])
        assert default[t][0] <= full[t][0] and default[t][1] >= full[t][1] * (1 - 1e-3), (t, default[t], full[t])
        assert zero[t][0] == 0
    # most of what the impostor method asks for, the cheapest impostor asks for too
    assert sum(d for d, _ in inf.values()) >= 0.9 * sum(d for d, _ in cheap.values())
    # a bad budget is named before any work
    proc = run_sylva("bake", stage, "--method", "auto", "--error-budget", "-1", "--bake-dir", tmp_path / "b")
    assert proc.returncode == 2 and "--error-budget" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_a_tree_whose_views_were_not_baked_is_drawn_as_a_volume(tmp_path):
    # the bake was made for a camera on one side; the frame is seen from the other, a quarter
    # turn away: the impostors' views are not there, so the auto method draws both trees as
    # volumes, and the frame is the volume delegate's (a black sky: the volume part's dome
    # mode does not matter)
    from pxr import Gf
    from sylva.jobs.render import RenderJob, check_job, delegate_job
    from sylva.plugins.impostor import session

    path_a, dims = box_asset(tmp_path, "a", n=9, value=1.2, color=(0.8, 0.3, 0.2))
    path_b, _ = box_asset(tmp_path, "b", n=9, value=1.2, color=(0.2, 0.5, 0.8))
    trees = [(path_a, dims, Gf.Matrix4d().SetTranslate(Gf.Vec3d(2.0, 0.0, 0.0))),
             (path_b, dims, Gf.Matrix4d().SetTranslate(Gf.Vec3d(-2.0, 0.0, 0.0)))]
    stages = {}
    for name, eye in (("baked", (14.0, 1.0, 2.0)), ("seen", (1.0, 14.0, 2.0))):
        (tmp_path / name).mkdir()
        st = stage_with_volumes(tmp_path, trees, eye=eye, target=(0.0, 0.0, 1.0), sun=(0.0, 0.0, 1.0),
                                sun_intensity=3.0, res=(96, 96), aperture=24.0, focal=35.0)
        stages[name] = tmp_path / name / "two.usda"
        st.GetRootLayer().Export(str(stages[name]))
    bake_dir = tmp_path / "bake"
    job = RenderJob(stage=str(stages["baked"]), frames="0", output=str(tmp_path / "x" / "f.####.exr"), method="auto",
                    bake_dir=str(bake_dir))
    st, frames, method, out_dir = check_job(job)
    session.bake(delegate_job(job, st, frames, method, out_dir), lambda m: None)
    seen = RenderJob(stage=str(stages["seen"]), frames="0", output=str(tmp_path / "y" / "f.####.exr"), method="auto",
                     bake_dir=str(bake_dir))
    st, frames, method, out_dir = check_job(seen)
    djob = delegate_job(seen, st, frames, method, out_dir)
    djob.say = lambda m: None
    shot = session.shot_of(djob, bake_dir, auto=True)
    shot._auto_of = lambda scene: auto.Request(math.inf, _model())
    aovs, _ = shot.render(0.0)
    stats = aovs["stats"]
    assert stats["auto_unbaked"] == 2 and stats["auto_volume"] == 2 and stats["auto_impostor"] == 0, stats
    ref = _render(tmp_path, stages["seen"], "ref", "--method", "volume", "--frames", "0")
    rgb, a, _ = _rgb(ref / "f.0000.exr")
    assert a.max() > 0.5                  # the trees are in the frame
    assert np.abs(aovs["color"] - rgb).max() < 2e-3


def test_a_bake_that_holds_more_serves_the_auto_method(tmp_path):
    # the impostor method's bake holds every view in sight: the auto method's smaller demand
    # (here none: a zero budget) is served by it, nothing baked again; the other way round
    # the auto bake holds too little and the impostor method bakes again
    stage = _two_boxes(tmp_path)
    bake_dir = tmp_path / "bake"
    first = run_sylva("bake", stage, "--bake-dir", bake_dir, "--frames", "0", "--method", "impostor", check=0)
    assert first.stdout.count(": baked") == 2, first.stdout
    atlases = sorted(bake_dir.glob("*/*.atlas.exr"))
    before = [(p.stat().st_mtime_ns, p.read_bytes()) for p in atlases]
    again = run_sylva("bake", stage, "--bake-dir", bake_dir, "--frames", "0", "--method", "auto",
                      "--error-budget", "0", check=0)
    assert again.stdout.count("up to date (its ") == 2, again.stdout
    assert [(p.stat().st_mtime_ns, p.read_bytes()) for p in atlases] == before
    other = tmp_path / "bake2"
    run_sylva("bake", stage, "--bake-dir", other, "--frames", "0", "--method", "auto", "--error-budget", "0", check=0)
    full = run_sylva("bake", stage, "--bake-dir", other, "--frames", "0", "--method", "impostor", check=0)
    assert full.stdout.count(": baked") == 2, full.stdout
