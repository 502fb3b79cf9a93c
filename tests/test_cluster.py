"""`sylva render --scheduler`: a real Dask scheduler and workers on loopback."""
import numpy as np
import pytest

from sylva import imageio
from conftest import SAMPLES, run_sylva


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


def test_unreachable_scheduler_is_an_input_error(tmp_path):
    proc = run_sylva("render", SAMPLES / "single_tree.usda", "--res", "8", "8", "-q", "--method", "volume",
                     "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "f.####.exr")
    assert proc.returncode == 2 and "cannot reach the Dask scheduler" in proc.stderr
