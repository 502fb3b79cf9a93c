"""The blend kernel's background compile (tools/warm): its argument types are
those of the real call, and a render on a cache without the kernel compiles it
in another process, waits for it, and loads it from the cache."""
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np

import sylva.kernels.blend as blend_mod
from conftest import SAMPLES, run_sylva
from sylva import cli
from sylva.io import imageio
from sylva.tools import warm


def test_the_warm_signature_is_the_real_calls_types(monkeypatch, tmp_path):
    """Every blend call of a real render (plain, deep, a camera inside a tree
    so near trees are volume layers) has the argument types warm compiles for."""
    want = {name: warm.signature(name) for name in warm.KERNELS}
    seen = {name: [] for name in warm.KERNELS}
    for name, (module, function, _) in warm.KERNELS.items():
        assert module == "sylva.kernels.blend"
        real = getattr(blend_mod, function)

        def spy(*args, real=real, name=name):
            seen[name].append(tuple(real.typeof_pyval(a) for a in args))
            return real(*args)

        monkeypatch.setattr(blend_mod, function, spy)
    out = tmp_path / "f.####.exr"
    base = ["render", str(SAMPLES / "single_tree.usda"), "--res", "24", "24", "-q", "--impostor-mode", "blend",
            "--bake-dir", str(tmp_path / "bake")]
    assert cli.main([*base, "--frames", "1", "-o", str(out)]) == 0
    assert cli.main([*base, "--frames", "1", "--deep", "2", "-o", str(tmp_path / "d.####.exr")]) == 0
    assert cli.main([*base, "--frames", "1", "-s", "near_radii=50", "-o", str(tmp_path / "n.####.exr")]) == 0
    assert len(seen["blend"]) == 3 and len(seen["bins"]) == 3 and seen["views"]
    for name, calls in seen.items():
        for got in calls:
            assert got == want[name], name + ": " + "; ".join(f"argument {i}: {g} != {w}"
                                                              for i, (g, w) in enumerate(zip(got, want[name])) if g != w)


def test_an_unknown_kernel_name_is_refused():
    proc = subprocess.run([sys.executable, "-m", "sylva.tools.warm", "nope"], capture_output=True, text=True)
    assert proc.returncode == 2 and "blend" in proc.stderr


def test_a_render_without_the_kernels_in_the_cache_compiles_them_in_the_background(tmp_path):
    """The cache without two of the blend mode's kernels (instance_views and
    bin_spheres: short compiles; the long render_blended goes the same way):
    the job starts their compile in another process, says so, waits for it
    and loads them (the job itself compiles neither), and the frame is the
    one a cached run renders."""
    here = Path(numba.config.CACHE_DIR)
    run_sylva("render", SAMPLES / "single_tree.usda", "--res", "8", "8", "--frames", "1", "-q", "--impostor-mode",
              "blend", "--bake-dir", tmp_path / "bake", "-o", tmp_path / "warm.####.exr", check=0)
    assert all(warm.cached(n) for n in warm.KERNELS)        # the suite's own cache holds them now
    root = tmp_path / "numba"
    seeded = root / here.name
    shutil.copytree(here, seeded, ignore=shutil.ignore_patterns("blend.bin_spheres-*", "blend.instance_views-*",
                                                                "warm-*"))
    env = {"NUMBA_CACHE_DIR": str(root)}
    args = ["render", SAMPLES / "single_tree.usda", "--res", "32", "32", "--frames", "1", "--impostor-mode", "blend",
            "--bake-dir", tmp_path / "bake"]
    work = tmp_path / "cwd"
    work.mkdir()
    first = run_sylva(*args, "-o", tmp_path / "a.####.exr", env=env, cwd=work, check=0)
    said = "blend.bin_spheres, blend.instance_views"
    assert f"sylva: compiling {said} in a background process" in first.stderr, first.stderr
    assert f"sylva: compiled {said} in the background" in first.stderr, first.stderr
    for kernel in ("bin_spheres", "instance_views"):
        assert f"compiled blend.{kernel} (" not in first.stderr, first.stderr      # not in the job too
        assert list(seeded.rglob(f"blend.{kernel}-*.nbi"))
    assert {p.name for p in seeded.glob("warm-*.lock")} == {"warm-bins.lock", "warm-views.lock"}
    assert not list(work.iterdir())            # nothing in the job's working folder
    second = run_sylva(*args, "-o", tmp_path / "b.####.exr", env=env, check=0)
    assert "compil" not in second.stderr, second.stderr       # all in the cache now
    a, _ = imageio.read_exr(tmp_path / "a.0001.exr")
    b, _ = imageio.read_exr(tmp_path / "b.0001.exr")
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)


def test_after_sylva_warm_renders_of_other_stages_compile_nothing(tmp_path, shot_bake):
    """`sylva warm` (what `make test` runs first, and a farm node may) compiles
    every kernel the methods' renders call: after it, renders of stages other than
    its own, with each method, mode and option that picks other kernels, load them
    all from numba's cache. The oracle is numba's own cache log: NUMBA_DEBUG_CACHE
    prints 'data saved' for each kernel it compiles into the cache. A second warm
    of the same sources does nothing."""
    run_sylva("warm", "-q", check=0)
    again = run_sylva("warm", check=0)
    assert "nothing to do" in again.stderr, again.stderr
    single, forest = SAMPLES / "single_tree.usda", SAMPLES / "forest.usda"
    near = ["--frames", "80", "--bake-dir", shot_bake]          # the forest's frame a tree's radius from trees
    renders = [(single, ["--method", "volume"]), (single, ["--method", "volume", "--quality", "draft"]),
               (single, ["--method", "impostor"]), (single, ["--impostor-mode", "paper"]),
               (single, ["--deep", "4"]), (single, ["--method", "auto"]),
               (forest, near), (forest, [*near, "--method", "auto", "--error-budget", "0.05"]),
               (forest, [*near, "-s", "near_radii=50"])]
    for i, (stage, extra) in enumerate(renders):
        bake = [] if stage == forest else ["--bake-dir", tmp_path / "bake"]
        proc = run_sylva("render", stage, "--res", "32", "18", "-q", *bake, "-o", tmp_path / f"r{i}" / "f.####.exr",
                         *extra, env={"NUMBA_DEBUG_CACHE": "1"}, check=0)
        log = (proc.stdout + proc.stderr).splitlines()
        assert any("data loaded" in ln for ln in log), "NUMBA_DEBUG_CACHE said nothing: the check checks nothing"
        saved = [ln.rsplit("/", 1)[-1] for ln in log if "data saved" in ln]
        assert not saved, f"{stage.name} {' '.join(map(str, extra))} compiled {saved}"
