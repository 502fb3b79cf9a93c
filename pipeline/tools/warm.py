"""Compile a long kernel in a process of its own while this one reads the
stage and bakes, so a machine's first render pays its compile on the other core.

numba compiles a kernel on its first call and keeps it in its on-disk cache
(kernels/__init__: the folder named by the kernels' source). The blend
kernel is the one long compile (benchmarks/compile.py): a job that will call
it and finds it missing from the cache starts `python -m sylva.tools.warm
blend`, which compiles it from arguments of the real call's types and saves
it to the cache; the job waits for that process just before its first call,
which then loads the kernel from the cache. Two processes warming one kernel
take turns on a lock in the cache folder: the second loads what the first
compiled. A warm that fails costs nothing but the wait: the job compiles the
kernel itself, as it would have. SYLVA_BACKGROUND_COMPILE=0 turns it off (the
job compiles every kernel itself, as benchmarks/compile.py times them).

`sylva warm` (warm_all) compiles every kernel the render and bake jobs call, on
both cores, before any job runs: a farm node's or a test suite's first task then
loads them from the cache instead of compiling them. It renders a stage of its
own (one small generated tree as a forest of two, a ground, the sun and a sky)
with each method, in fresh processes, while a background process (start)
compiles the blend kernels, the longest. A stamp in the cache folder, keyed by
Sylva's sources, makes a second warm a no-op.

The argument builders below give the types of the real calls (the impostor
delegate's); tests/test_warm.py checks them against a real render's.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _blend_args():
    """Arguments of kernels.blend.render_blended with the types the impostor
    delegate passes (one pixel, one instance: only their types are used)."""
    from sylva.kernels.blend import BlendOptions, Instances, Prototypes
    from sylva.kernels.camera import Camera, Film, Lights
    from sylva.kernels.impostor import Ground

    f8, f4, i8 = np.float64, np.float32, np.int64

    def a(ndim, dtype):
        return np.zeros((1,) * ndim, dtype)

    camera = Camera(a(2, f8), False, 1.0, 1.0, 1.0, 0.0, 0.0, 0.1, 1e3, 1, 1)
    instances = Instances(a(1, i8), a(3, f8), a(2, f8), a(1, f8), a(1, i8), a(1, np.uint8), a(2, f8), a(4, f4))
    prototypes = Prototypes(a(2, f8), a(2, f8), a(2, f8), a(1, f8), a(1, np.int32), a(1, i8), a(3, f8))
    ground = Ground(a(3, f8), a(3, f8), a(1, i8), a(2, f8))
    sun_map = (a(2, f8), 1.0, 1.0, 1.0, 1, 1, a(1, i8), a(1, f8), a(1, f4), a(1, i8))
    sky_map = (a(1, i8), a(2, f8), a(2, f4))
    lights = Lights(a(1, f8), a(1, f8), a(1, f8), a(1, f8), False, False, a(2, f8), a(3, f4), a(3, f4), a(3, f4),
                    a(2, f8), a(2, f8), a(1, f8), 0)
    film = Film(a(3, f4), a(2, f4), a(2, f4), 0, a(4, f4), a(2, np.int32))
    return (camera, instances, (a(1, i8), a(1, i8)), prototypes, (a(2, i8), a(2, i8), a(3, i8)),
            (a(1, np.uint16), a(1, f4)), BlendOptions(1, 1, False), ground, sun_map, sky_map, lights, film,
            a(1, np.uint8), (a(1, i8), a(2, f4)))


def _bins_args():
    """Arguments of kernels.blend.bin_spheres as the impostor delegate passes them."""
    f8 = np.float64
    return (np.zeros((3, 4), f8), False, 1.0, 1.0, 1.0, 0.0, 0.0, 1, 1, np.zeros((1, 3), f8), np.zeros(1, f8),
            np.zeros(1, np.uint8))


def _views_args():
    """Arguments of kernels.blend.instance_views as method/viewblend passes them."""
    f8, i8 = np.float64, np.int64
    return (np.zeros(3, f8), np.zeros(1, i8), np.zeros((1, 3, 4), f8), np.zeros(1, i8), np.zeros((1, 7), f8),
            np.zeros((1, 3), f8), np.zeros(1, i8), np.zeros(1, np.int32), np.zeros((1, 1), i8), 1,
            np.zeros((1, 16), f8), np.zeros(1, np.uint8))


# name: (module, function, builder of arguments of the real call's types)
KERNELS = {"blend": ("sylva.kernels.blend", "render_blended", _blend_args),
           "bins": ("sylva.kernels.blend", "bin_spheres", _bins_args),
           "views": ("sylva.kernels.blend", "instance_views", _views_args)}
_running: dict[str, tuple] = {}     # name: (process, start time, its stderr, say, its names)


def dispatcher(name: str):
    import importlib

    module, function, _ = KERNELS[name]
    return getattr(importlib.import_module(module), function)


def signature(name: str) -> tuple:
    """The numba argument types of kernel `name`'s real call."""
    d = dispatcher(name)
    return tuple(d.typeof_pyval(v) for v in KERNELS[name][2]())


def cached(name: str) -> bool:
    """Whether numba's disk cache holds kernel `name` for the real call's
    types (read from the cache's index, as the dispatcher reads it; True when
    that cannot be told, so nothing is started)."""
    d = dispatcher(name)
    try:
        key = d._cache._index_key(signature(name), d.targetctx.codegen())
        return key in d._cache._cache_file._load_index()
    except Exception:       # a numba without these internals: compile in place, as before
        return True


def _lock_path(name: str) -> Path:
    import numba

    import sylva.kernels  # noqa: F401  (sets numba's cache folder: kernels/__init__)

    return Path(numba.config.CACHE_DIR) / f"warm-{name}.lock"


def _label(name: str) -> str:
    module, function, _ = KERNELS[name]
    return f"{module.rsplit('.', 1)[-1]}.{function}"


def start(names, say=None) -> list[str]:
    """Start one background process compiling each kernel in `names` that the
    cache lacks (kernels a process started already are left alone); returns
    the names it compiles. say: where its messages go (None: nowhere)."""
    if os.environ.get("SYLVA_BACKGROUND_COMPILE", "1") == "0":     # compile in the job (benchmarks/compile.py)
        return []
    missing = [n for n in names if n not in _running and not cached(n)]
    if not missing:
        return []
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen([sys.executable, "-m", "sylva.tools.warm", *missing], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=log)
    entry = (proc, time.perf_counter(), log, say, tuple(missing))
    for name in missing:
        _running[name] = entry
    if say:
        say(f"sylva: compiling {', '.join(map(_label, missing))} in a background process while the stage is "
            "read and baked (once per machine)")
    return missing


def wait(*names: str) -> bool:
    """Before the first call of any of the kernels `names`: wait for the
    background compile that holds them, if one runs (saying so through the
    `say` that start was given). True when it finished and the cache holds
    its kernels; False when none ran or it failed (the caller's calls compile
    them, as without a warm)."""
    entry = next((_running[n] for n in names if n in _running), None)
    if entry is None:
        return False
    proc, t0, log, say, names = entry
    for n in names:
        _running.pop(n, None)
    what = ", ".join(map(_label, names))
    if proc.poll() is None and say:
        say(f"sylva: waiting for the background compile of {what} ({time.perf_counter() - t0:.0f} s so far)")
    rc = proc.wait()
    log.seek(0)
    err = log.read().strip().splitlines()
    log.close()
    if rc != 0:
        if say:
            say(f"sylva: note: the background compile of {what} failed (exit {rc}"
                f"{': ' + err[-1] if err else ''}); compiling here")
        return False
    if say:
        say(f"sylva: compiled {what} in the background ({time.perf_counter() - t0:.0f} s)")
    return True


def stop_all() -> None:
    """End every background compile this process started (a job that stops early)."""
    for proc, _, log, _, _ in set(_running.values()):
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()
    _running.clear()


def compile_kernel(name: str) -> float:
    """Compile kernel `name` for the real call's types into the disk cache,
    holding the cache folder's lock for it; seconds taken (0 when another
    process had compiled it meanwhile: the dispatcher then loads it)."""
    import fcntl

    lock = _lock_path(name)
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            t0 = time.perf_counter()
            was_cached = cached(name)
            dispatcher(name).compile(signature(name))
            return 0.0 if was_cached else time.perf_counter() - t0
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def warm_jobs() -> list[tuple[str, list]]:
    """What warm_all renders, each a fresh `sylva render` of its stage: (label, extra
    arguments), as each built-in delegate declares them (its module's WARM: the
    settings whose kernels differ), in the registry's order."""
    from sylva import registry

    jobs = []
    for name, info in registry.discover().items():
        if info.kind == "delegate" and info.builtin:
            for label, extra in getattr(registry.load(name, "delegate"), "WARM", ()):
                jobs.append((label, ["--method", name, *extra]))
    return jobs


def sources_key() -> str:
    """SHA-256 of Sylva's Python sources (pipeline, plugins): a change to any
    of them may change the types a kernel is called with."""
    import hashlib

    import sylva
    import sylva.plugins

    h = hashlib.sha256()
    for root in (Path(sylva.__file__).parent, Path(sylva.plugins.__file__).parent):
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _stamp_path() -> Path:
    return _lock_path("all").with_name(f"warm-all-{sources_key()}.done")


def _warm_stage(folder: Path) -> Path:
    """The stage warm_all renders: a small generated oak twice in a forest
    instancer, on the ground under the sun and a sky, a camera at two frames."""
    from pxr import UsdGeom

    from sylva.scene import authoring, trees

    asset = authoring.write_tree_asset(folder / "assets", "oak", trees.spec_for("oak", seed=1, size=20, height=6.0))
    layout = authoring.write_forest_layout(folder / "layout.usda", {"oak": str(asset.relative_to(folder))},
                                           [(0, 0, 0), (5, 2, 0)], [0.0, 70.0], [1.0, 0.8], [0, 0])
    path = folder / "warm.usda"
    stage = authoring.new_layer_stage(path)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    authoring.define_environment(stage, ground_size=200.0)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    stage.DefinePrim("/World/Forest").GetReferences().AddReference(f"./{layout.name}")
    UsdGeom.Scope.Define(stage, "/Cameras")
    authoring.define_camera(stage, "/Cameras/main", {1.0: authoring.look_at((-20, -14, 4), (2, 1, 3)),
                                                     2.0: authoring.look_at((-19, -15, 4), (2, 1, 3))})
    authoring.define_render_settings(stage, "/Cameras/main", (48, 32), "out/warm.####.exr")
    return authoring.save_layer_stage(stage, path)


def warm_all(say=print) -> float:
    """Compile every kernel the render and bake jobs call into the disk cache,
    on both cores; seconds taken (0: a warm of these sources had finished
    before). Raises RuntimeError naming the job that failed."""
    stamp = _stamp_path()
    if stamp.exists():
        say("sylva warm: the kernels are compiled for this version (nothing to do)")
        return 0.0
    t0 = time.perf_counter()
    names = start(KERNELS)      # the longest compile on the other core while the jobs below compile theirs
    if names:
        say(f"sylva warm: compiling {', '.join(map(_label, names))} in a background process")
    try:
        with tempfile.TemporaryDirectory(prefix="sylva-warm-") as tmp:
            stage = _warm_stage(Path(tmp))
            jobs = warm_jobs()
            for i, (label, extra) in enumerate(jobs):
                say(f"sylva warm: [{i + 1}/{len(jobs)}] {label} ({time.perf_counter() - t0:.0f} s so far)")
                proc = subprocess.run([sys.executable, "-m", "sylva", "render", str(stage), "--frames", "1:2",
                                       "-q", "--bake-dir", str(Path(tmp) / "bake"), "-o",
                                       str(Path(tmp) / f"out{i}" / "f.####.exr"), *extra],
                                      stdin=subprocess.DEVNULL, capture_output=True, text=True)
                if proc.returncode != 0:
                    last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
                    raise RuntimeError(f"sylva warm: rendering {label} failed (exit {proc.returncode}): {last}")
        # a background compile that failed was made good by the jobs: each compiles what it lacks
        wait(*names)
    finally:
        stop_all()
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(f"{time.time():.0f}\n")
    seconds = time.perf_counter() - t0
    say(f"sylva warm: every kernel compiled in {seconds:.0f} s (once for this version on this machine)")
    return seconds


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    unknown = [n for n in argv if n not in KERNELS]
    if not argv or unknown:
        print(f"sylva.tools.warm: kernels to compile, from: {', '.join(KERNELS)}", file=sys.stderr)
        return 2
    try:
        # below the job: its bake (both cores) is the longer path on a first run, and this
        # compile finishes on what the bake leaves (make render: it ends before the bake)
        os.nice(10)
    except OSError:
        pass
    for name in argv:
        compile_kernel(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
