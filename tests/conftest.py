import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import sylva  # noqa: F401  (registers the schemas before any test touches USD)

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_stages"


def run_sylva(*args, env=None, cwd=None, check=None, fresh=False):
    """Run the CLI as a user would: `sylva ARGS`, its exit code, and what it
    wrote to stdout and stderr (a subprocess.CompletedProcess).

    By default it runs in this process: `sylva.cli.main` with stdout and
    stderr captured at the file descriptors (USD's, OpenImageIO's and numba's
    own messages too), so the interpreter, USD, OpenImageIO and the kernels
    load once per test worker instead of once per run (about 2 s a run, 350
    runs in the suite); cwd is entered for the run and left after it. Runs
    that depend on what a process starts with go to a fresh interpreter,
    exactly as the `sylva` command does: env given, fresh=True, a test
    marked cli_subprocess (test_robustness, test_validation: the CLI's exit
    codes, messages and files under bad input, kills and signals),
    a layer held open here with edits not saved (see _layers_as_on_disk), or
    SYLVA_TEST_SUBPROCESS=1 (every run, as the suite ran before). With SYLVA_SUBPROC_LOG set, each run appends a JSON line (test,
    arguments, wall seconds, exit code, where it ran) to that file."""
    import time as _t
    _t0 = _t.time()
    fresh = fresh or bool(_FRESH and _FRESH[-1])
    in_process = not (env or fresh or os.environ.get("SYLVA_TEST_SUBPROCESS") == "1") and _layers_as_on_disk()
    if in_process:
        here = os.getcwd()
        try:
            if cwd is not None:
                os.chdir(cwd)
            proc = _run_in_process([str(a) for a in args])
        finally:
            os.chdir(here)
    else:
        full_env = dict(os.environ)
        full_env.update(env or {})
        proc = subprocess.run([sys.executable, "-m", "sylva", *map(str, args)], capture_output=True,
                              text=True, env=full_env, cwd=cwd, timeout=900)
    if os.environ.get("SYLVA_SUBPROC_LOG"):
        import json
        with open(os.environ["SYLVA_SUBPROC_LOG"], "a") as fh:
            fh.write(json.dumps({"test": os.environ.get("PYTEST_CURRENT_TEST", ""), "args": [str(a) for a in args][:6],
                                 "wall": round(_t.time() - _t0, 2), "rc": proc.returncode,
                                 "in_process": in_process}) + "\n")
    if check is not None:
        assert proc.returncode == check, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


_FRESH: list = []      # per running test: whether it is marked cli_subprocess


@pytest.fixture(autouse=True)
def _cli_as_a_process(request):
    """Tests marked cli_subprocess (the CLI's exit codes, messages and files as
    a process shows them) run every `sylva` in a fresh interpreter."""
    _FRESH.append(request.node.get_closest_marker("cli_subprocess") is not None)
    yield
    _FRESH.pop()


def _layers_as_on_disk() -> bool:
    """Make the layers this process holds open read as a fresh process would
    read their files: each reloaded where its file changed since (a test that
    edited a stage's text, or saved it through another stage), and False
    (run in a fresh interpreter) when one has edits not saved: USD keeps one
    layer per file, and the CLI run here would open the test's copy."""
    from pxr import Sdf, Tf

    layers = [layer for layer in Sdf.Layer.GetLoadedLayers() if not layer.anonymous and layer.realPath]
    if any(layer.dirty for layer in layers):
        return False
    for layer in layers:
        try:
            layer.Reload()             # nothing when the file is as it was read
        except Tf.ErrorException:
            pass                       # gone, or no longer parses: the run opens it again and says so
    return True


def _run_in_process(argv):
    """sylva.cli.main(argv) with fds 1 and 2 (and sys.stdout, sys.stderr on them)
    sent to temporary files; an argparse exit is its exit code."""
    import io
    import tempfile

    from sylva import cli

    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        saved, streams = (os.dup(1), os.dup(2)), (sys.stdout, sys.stderr)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True)
        try:
            try:
                code = cli.main(argv)
            except SystemExit as exc:          # argparse: --help, or a bad option (exit 2)
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            sys.stdout, sys.stderr = streams
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        out.seek(0)
        err.seek(0)
        return subprocess.CompletedProcess(["sylva", *argv], int(code), out.read().decode(errors="replace"),
                                           err.read().decode(errors="replace"))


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
