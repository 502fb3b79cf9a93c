"""`sylva render --scheduler`: a real Dask scheduler and workers on loopback."""
import numpy as np
import pytest

from sylva.io import imageio
from conftest import SAMPLES, run_sylva

# a cluster of two worker processes takes both cores, and the killed-worker case times its
# recovery: these run after the rest of the suite, alone (make test's second pass)
pytestmark = pytest.mark.serial


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as c:
        yield c.scheduler_address


def test_frames_render_on_the_cluster_as_they_do_here(cluster, tmp_path):
    args = ["--frames", "1,13", "--res", "40", "40", "-q", "--write-emit"]
    remote = run_sylva("render", SAMPLES / "single_tree.usda", *args, "--scheduler", cluster,
                       "-o", tmp_path / "remote" / "f.####.exr")
    assert remote.returncode == 0, remote.stderr
    assert "bake: oak: baked" in remote.stderr
    run_sylva("render", SAMPLES / "single_tree.usda", *args, "-o", tmp_path / "local" / "f.####.exr",
              check=0)
    for f in (1, 13):
        a = imageio.read_exr(tmp_path / "remote" / f"f.{f:04d}.exr")[0]
        b = imageio.read_exr(tmp_path / "local" / f"f.{f:04d}.exr")[0]
        np.testing.assert_allclose(a["R"], b["R"], atol=1e-6)
        assert str(tmp_path / "remote" / f"f.{f:04d}.exr") in remote.stdout
    # --write-emit: each worker's frame layers join one clip set
    clips = (tmp_path / "remote" / "emit" / "single_tree.emit.usda").read_text()
    assert "single_tree.emit.0001.usda" in clips and "single_tree.emit.0013.usda" in clips


def test_a_worker_keeps_the_volume_light_across_the_chunks_of_a_shot(tmp_path, sample_copy):
    """One worker, chunks of one frame: the second chunk makes no light (the
    EXR header's counts), the frames equal a local render's, and a shot of the
    stage with its sun turned makes its light again on the same worker."""
    import json

    from distributed import LocalCluster

    def counts(path):
        return json.loads(imageio.read_exr(path)[1]["sylva:counts"])

    args = ["--frames", "1,13", "--res", "40", "40", "-q", "--method", "volume", *FAST_LIGHT]
    stage = sample_copy / "single_tree.usda"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as c:
        farm = lambda out: run_sylva("render", stage, *args, "--chunk", "1", "--scheduler", c.scheduler_address,  # noqa
                                     "-o", out / "f.####.exr", check=0)
        farm(tmp_path / "a")
        first, second = (counts(tmp_path / "a" / f"f.{f:04d}.exr") for f in (1, 13))
        assert (first["lit_new"], second["lit_new"], second["lit_instances"]) == (1, 0, 1), (first, second)
        assert second["sky_tiles"] >= first["sky_tiles"]         # the ground's sky tiles kept, more as seen
        layer = Sdf.Layer.FindOrOpen(str(stage))
        opened = Usd.Stage.Open(layer)
        sun = next(p for p in opened.Traverse() if p.GetTypeName() == "DistantLight")
        turn = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 20))
        sun.GetAttribute("xformOp:transform").Set(sun.GetAttribute("xformOp:transform").Get() * turn)
        layer.Save()
        farm(tmp_path / "b")
        assert counts(tmp_path / "b" / "f.0001.exr")["lit_new"] == 1
    run_sylva("render", stage, *args, "-o", tmp_path / "local" / "f.####.exr", check=0)
    for f in (1, 13):
        assert np.array_equal(_pixels(tmp_path / "local" / f"f.{f:04d}.exr"), _pixels(tmp_path / "b" / f"f.{f:04d}.exr"))


def test_unreachable_scheduler_is_an_input_error(tmp_path):
    # a refused connection is retried until the connect timeout: 2 s here, not the default's 10
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--res", "8", "8", "-q", "--method", "volume",
                     "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "f.####.exr",
                     env={"SYLVA_SCHEDULER_TIMEOUT": "2"})
    assert proc.returncode == 2 and "cannot reach the Dask scheduler" in proc.stderr


# -- the farm, real and faulty ------------------------------------------------------------------------------------
import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from pxr import Gf, Sdf, Usd  # noqa: E402

# 24 frames at 64x36: the farm's chunks, kills and bit-identity do not need more pixels, and the
# impostor's bake (the shot's, made on the farm) is a third of its cost at 160x90
FOREST_ARGS = ["--frames", "41:64", "--res", "64", "36", "-q"]
# the volume at its draft settings (grid light at two voxels a step, half the rays: the forest's
# light in a third of preview's time, frames in a fraction of a second): these tests are about
# the farm, not the light
FAST_LIGHT = ["--quality", "draft"]


def _frames(folder):
    return sorted(folder.glob("f.*.exr"))


def _pixels(path):
    return imageio.read_exr_pixels(path)[0]


@pytest.fixture
def nanny_cluster():
    """Two worker processes behind nannies, which restart a worker that dies."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as c:
        yield c.scheduler_address


@pytest.mark.slow
@pytest.mark.parametrize("method", ["impostor", "volume"])
def test_a_shot_survives_a_worker_killed_mid_shot(nanny_cluster, tmp_path, method):
    """24 frames in chunks of 2; one worker process gets SIGKILL once the first frame is
    written. The shot completes, every frame equals the undisturbed local render bit for
    bit, nothing is left half-written, and the bake is not done again."""
    from distributed import Client

    extra = ["--method", method, *(FAST_LIGHT if method == "volume" else [])]
    out = tmp_path / "farm"
    cmd = [sys.executable, "-m", "sylva", "render", str(SAMPLES / "forest.usda"), *FOREST_ARGS, *extra,
           "--chunk", "2", "--scheduler", nanny_cluster, "-o", str(out / "f.####.exr")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 600
    while not _frames(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the shot ended before a worker could be killed: " + proc.stderr.read()
    with Client(nanny_cluster) as c:
        pids = c.run(os.getpid)
    victim = sorted(pids.values())[0]
    os.kill(victim, signal.SIGKILL)
    killed_at = time.time()
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr
    with Client(nanny_cluster) as c:        # the nanny brought a worker back
        assert len(c.scheduler_info()["workers"]) == 2 and victim not in c.run(os.getpid).values()
    # the undisturbed render here, from the farm's bake (a second bake of the forest would be most of
    # this test's time; the bake's own determinism is test_bake's)
    run_sylva("render", SAMPLES / "forest.usda", *FOREST_ARGS, *extra, "-o", tmp_path / "local" / "f.####.exr",
              "--bake-dir", out / "bake", check=0)
    farm, local = _frames(out), _frames(tmp_path / "local")
    assert [p.name for p in farm] == [p.name for p in local] and len(farm) == 24
    for a, b in zip(farm, local):
        assert np.array_equal(_pixels(a), _pixels(b)), a.name
    assert not [p for p in out.rglob("*") if ".sylva-" in p.name]      # no temporary left behind
    if method == "impostor":
        atlases = list((out / "bake").rglob("*.atlas.exr"))
        assert atlases and max(p.stat().st_mtime for p in atlases) < killed_at


def test_a_chunk_failing_on_bad_input_stops_the_shot_with_its_message(cluster, tmp_path, sample_copy):
    """The sun's intensity turns negative at frame 50, which only the task rendering
    frame 50 reads: the shot stops with that one line, the frames before stay."""
    layer = Sdf.Layer.FindOrOpen(str(sample_copy / "forest.usda"))
    stage = Usd.Stage.Open(layer)
    sun = next(p for p in stage.Traverse() if p.GetTypeName() == "DistantLight")
    attr = sun.GetAttribute("inputs:intensity")
    for t, v in ((1.0, 1.0), (49.0, 1.0), (50.0, -1.0)):
        attr.Set(v, t)
    layer.Save()
    out = tmp_path / "out"
    proc = run_sylva("render", sample_copy / "forest.usda", *FOREST_ARGS, "--method", "volume", *FAST_LIGHT,
                     "--chunk", "3", "--scheduler", cluster, "-o", out / "f.####.exr")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Sun.inputs:intensity: -1.0 must be finite and non-negative" in lines[0], proc.stderr
    kept = _frames(out)
    assert all(int(p.name.split(".")[1]) < 50 for p in kept)
    for p in kept:                       # whole frames only
        assert _pixels(p).shape == (36, 64, 5)


def _bake_task_keys(stage_path, tmp_path) -> dict:
    """asset -> the key of its bake task, as the farm submits them (the delegate's shot_tasks)."""
    from sylva import registry
    from sylva.jobs.render import RenderJob, check_job, delegate_job

    job = RenderJob(stage=str(stage_path), res=(160, 90), method="impostor", bake_dir=str(tmp_path / "bake"),
                    output=str(tmp_path / "o" / "f.####.exr"))
    stage, frames, method, out_dir = check_job(job)
    tasks = registry.delegate(method).shot_tasks(delegate_job(job, stage, frames, method, out_dir))
    return {t.args[2]: t.key for t in tasks}


def test_bake_keys_follow_what_the_bake_depends_on(sample_copy, tmp_path):
    a = _bake_task_keys(sample_copy / "forest.usda", tmp_path)
    assert a == _bake_task_keys(sample_copy / "forest.usda", tmp_path) and len(a) == 8
    assert all(key.startswith(f"sylva-bake-{asset}-") for asset, key in a.items())
    payload = sample_copy / "assets" / "trees" / "oak" / "oak.payload.usda"
    payload.write_text(payload.read_text().replace("float sylva:gamma = 4", "float sylva:gamma = 5"))
    b = _bake_task_keys(sample_copy / "forest.usda", tmp_path)
    assert {k for k in a if a[k] != b[k]} == {"oak"}


@pytest.mark.parametrize("value", ["0", "x", "2.5"])
def test_bad_chunk_is_an_input_error_before_any_work(tmp_path, value):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--res", "8", "8", "-q", "--chunk", value,
                     "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "f.####.exr")
    assert proc.returncode == 2 and f"--chunk {value}" in proc.stderr
    assert not list(tmp_path.iterdir())


def test_chunks_split_a_shot_into_consecutive_frames():
    from sylva.jobs import cluster as cluster_mod

    frames = [float(f) for f in range(41, 65)]
    assert cluster_mod.chunks(frames, 5)[-1] == [61.0, 62.0, 63.0, 64.0]
    assert sum(cluster_mod.chunks(frames, 5), []) == frames
    assert cluster_mod.chunk_size("auto", 24, 2) == 12 and cluster_mod.chunk_size("auto", 3, 8) == 1
    assert cluster_mod.chunk_size("5", 24, 2) == 5
