import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import sylva  # noqa: F401  (registers the schemas before any test touches USD)

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_stages"


def run_sylva(*args, env=None, cwd=None, check=None):
    """Run the CLI in a fresh interpreter, as a user would. With SYLVA_SUBPROC_LOG
    set, each run appends a JSON line (test, arguments, wall seconds, exit code)
    to that file: where the suite's subprocess time goes."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    import time as _t
    _t0 = _t.time()
    proc = subprocess.run([sys.executable, "-m", "sylva", *map(str, args)], capture_output=True,
                          text=True, env=full_env, cwd=cwd, timeout=900)
    if os.environ.get("SYLVA_SUBPROC_LOG"):
        import json
        with open(os.environ["SYLVA_SUBPROC_LOG"], "a") as fh:
            fh.write(json.dumps({"test": os.environ.get("PYTEST_CURRENT_TEST", ""), "args": [str(a) for a in args][:6],
                                 "wall": round(_t.time() - _t0, 2), "rc": proc.returncode}) + "\n")
    if check is not None:
        assert proc.returncode == check, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture
def sample_copy(tmp_path):
    """A private copy of sample_stages/ that a test may break."""
    dst = tmp_path / "stages"
    shutil.copytree(SAMPLES, dst, ignore=shutil.ignore_patterns("render", "*.bake.*", ".sylva-cache", "trees_detailed",
                                                                  "detailed_forest*"))
    return dst


def _run_root(tmp_path_factory) -> Path:
    """The folder this pytest run shares between its xdist workers (each
    worker's basetemp is a folder below it), else the run's basetemp."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session")
def shot_bake_master(tmp_path_factory):
    """The sample forest's bake as `sylva render` of the shot makes it (its whole
    camera path at the stage's 1280x720), made once a run by the first worker that
    asks, the other waiting on a lock: the bake is most of the time of every test
    that renders the forest with impostors, and a finer bake serves a smaller
    frame's render (the bake's `covering`). Tests take copies (shot_bake)."""
    import fcntl

    root = _run_root(tmp_path_factory) / "forest-bake"
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "done").exists():
            run_sylva("bake", SAMPLES / "forest.usda", "--frames", "1:120", "--bake-dir", root / "bake", check=0)
            (root / "done").touch()
    return root / "bake"


@pytest.fixture
def shot_bake(shot_bake_master, tmp_path):
    """A private copy of shot_bake_master (a test's render may add to it)."""
    dst = tmp_path / "shot-bake"
    shutil.copytree(shot_bake_master, dst)
    return dst
