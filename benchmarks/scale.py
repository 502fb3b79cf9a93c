"""How a frame's cost grows with the forest: both methods on forests of N trees
around one camera path.

    .venv/bin/python benchmarks/scale.py [--sizes 128,1024,4096,16384] [--frames 1,55]
                                         [--res 640 360] [--reference-sizes 128,1024,4096,16384]

Each forest is the sample shot (camera path, lights, render settings) over N
of the sample's trees on a jittered square grid 12 m apart
(`sample_stages/build.py --forest N`; 16,384 is `large_forest.usda`'s), in a
temporary folder. Per forest, each in its own child process (its own peak RSS):
the bake (seconds, bytes; its demand is per prototype and direction, so it
should not grow with N), the impostor (blend mode) and the reference
(`--method volume`) frame by frame in memory as `sylva render` runs them,
after a JIT warm-up. Once per forest: the impostor's job setup with its first
frame. Per frame: seconds per phase, trees drawn and culled (the impostor's
frustum and LOD planning); for the reference its samples, the light it made
(the per-voxel light of the trees the frame can newly see, the ground's
sky-map tiles its rays newly hit: seconds, instances lit, tiles) apart from
its camera pass. The reference's JIT is warmed on the single-tree sample (a
warm-up on the forest would make light for it).

Writes benchmarks/results/scale.json and scale.png (log-log seconds a frame
against trees, both methods); the last line states the impostor's ratio of
per-frame time and of peak RSS between the largest and the smallest forest
(targets: at most 3x and 2x).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def make_forest(folder: Path, n: int) -> Path:
    """forest_<n>.usda in folder, its assets the sample's (linked, not copied)."""
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "assets").exists():
        os.symlink(ROOT / "sample_stages" / "assets", folder / "assets")
    sys.path.insert(0, str(ROOT / "sample_stages"))
    import build

    return build.write_forest_shot(folder, n, f"forest_{n}")


def child(kind: str, stage: Path, frames: list[float], res, bake_dir: Path) -> None:
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.cache import Cache
    from sylva.jobs import bake
    from sylva.plugins.impostor import shot
    from sylva.scene import scene_index

    report = {"kind": kind, "frames": {}}
    # JIT warm-up on the single-tree sample (the same kernels and types): a warm-up
    # on the forest itself would pay its whole light pass, which grows with the trees
    warm = scene_index.open_stage(ROOT / "sample_stages" / "single_tree.usda")
    if kind == "warm":
        # a process of its own compiles every kernel into numba's disk cache first, so
        # no measured process pays the compiler's time or memory (its peak RSS)
        registry.load("volume", "delegate").render(scene_index.read_scene(warm, 1.0, resolution=(8, 8)), {})
        shot.Shot(stage, bake_dir, mode="blend", resolution=(8, 8), say=lambda m: None).render(frames[0])
        print(json.dumps(report))
        return
    if kind == "bake":
        delegate = registry.load("volume", "delegate")     # the bake's kernels are the reference's: warm them
        delegate.render(scene_index.read_scene(warm, 1.0, resolution=(8, 8)), {})
        t0 = time.perf_counter()
        bake.bake(stage, None, bake_dir=bake_dir, resolution=res, out=lambda m: None)
        report["bake_seconds"] = time.perf_counter() - t0
        report["bake_bytes"] = sum(p.stat().st_size for p in bake_dir.rglob("*.exr"))
    elif kind == "volume":
        delegate = registry.load("volume", "delegate")
        st = scene_index.open_stage(stage)
        delegate.render(scene_index.read_scene(warm, 1.0, resolution=(8, 8)), {})
        light = Cache.unbounded()   # the job's cache: each frame makes the light of what it newly sees
        for f in frames:
            t0 = time.perf_counter()
            scene = scene_index.read_scene(st, f, resolution=res)
            t1 = time.perf_counter()
            aovs = delegate.render(scene, {}, cache=light)
            t2 = time.perf_counter()
            stats = aovs.get("stats", {})
            report["frames"][str(f)] = {
                "seconds": t2 - t0, "scene_seconds": t1 - t0,
                "light_seconds": stats["light_seconds"], "camera_seconds": stats["render_seconds"],
                "samples": int(stats.get("samples", 0)), "lit_instances": stats["lit_instances"],
                "lit_new": stats["lit_new"], "sky_tiles": stats["sky_tiles"], "sky_tiles_total": stats["sky_tiles_total"]}
        report["light_seconds"] = sum(v["light_seconds"] for v in report["frames"].values())
    else:
        shot.Shot(stage, bake_dir, mode="blend", resolution=(8, 8), say=lambda m: None).render(frames[0])   # this
        # forest's bakes and packing are per shot: warmed here on the forest, then the job measured is a new one
        t0 = time.perf_counter()
        job = shot.Shot(stage, bake_dir, mode="blend", resolution=res, say=lambda m: None)
        job.render(frames[0])
        report["once_seconds"] = time.perf_counter() - t0
        for f in frames:
            t0 = time.perf_counter()
            aovs, timings = job.render(f)
            stats = aovs.get("stats", {})
            report["frames"][str(f)] = {"seconds": time.perf_counter() - t0, **timings,
                                        **{k: int(stats[k]) for k in ("drawn", "culled", "inside") if k in stats}}
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(report))


def run_child(*argv):
    proc = subprocess.run([sys.executable, __file__, *map(str, argv)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"child {argv[:3]} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def chart(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for kind, label, marker in (("impostor", "impostor (blend)", "o"), ("volume", "reference (volume)", "s")):
        pts = [(r["trees"], r[kind]["mean_seconds"]) for r in result["forests"] if r.get(kind)]
        if pts:
            ax.loglog(*zip(*pts), marker=marker, label=label)
    ax.set_xlabel("trees in the forest")
    ax.set_ylabel("seconds a frame (mean over the frames)")
    ax.set_title(f"Cost a frame against forest size, {result['resolution'][0]}x{result['resolution'][1]}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _write(res, frames, forests, failed) -> dict:
    """scale.json and scale.png of the forests measured so far."""
    small, large = forests[0], forests[-1]
    result = {"resolution": list(res), "frames": frames, "forests": forests, "failed": failed,
              "impostor_time_ratio": large["impostor"]["mean_seconds"] / small["impostor"]["mean_seconds"],
              "impostor_rss_ratio": large["impostor"]["peak_rss_mb"] / small["impostor"]["peak_rss_mb"],
              "targets": {"impostor_time_ratio": 3.0, "impostor_rss_ratio": 2.0}}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "scale.json").write_text(json.dumps(result, indent=1) + "\n")
    chart(result, RESULTS / "scale.png")
    return result


def _reference_dome() -> str:
    """The reference's dome mode (its delegate's default: the run passes no settings)."""
    from sylva import registry

    return registry.load("volume", "delegate").DEFAULTS["sky_shadows"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="128,1024,4096,16384")
    ap.add_argument("--reference-sizes", default=None, help="sizes the reference renders (default: all)")
    ap.add_argument("--frames", default="1,55")
    ap.add_argument("--res", nargs=2, type=int, default=(640, 360))
    ap.add_argument("--child")
    ap.add_argument("--stage", type=Path)
    ap.add_argument("--bake-dir", type=Path)
    ap.add_argument("--update", action="store_true",
                    help="measure only --sizes again; keep the other forests of scale.json (same frames and "
                         "resolution), each row saying when it was measured")
    args = ap.parse_args()
    frames = [float(f) for f in args.frames.split(",")]
    res = tuple(args.res)
    if args.child:
        child(args.child, args.stage, frames, res, args.bake_dir)
        return 0
    sizes = [int(n) for n in args.sizes.split(",")]
    ref_sizes = set(int(n) for n in (args.reference_sizes or args.sizes).split(","))
    forests, failed = [], []
    kept = []
    if args.update:
        old = json.loads((RESULTS / "scale.json").read_text())
        if old["frames"] != frames or tuple(old["resolution"]) != res:
            raise SystemExit(f"--update: scale.json has frames {old['frames']} at {old['resolution']}, "
                             f"not {frames} at {list(res)}")
        kept = [r for r in old["forests"] if r["trees"] not in sizes]

    def rows():
        return sorted(kept + forests, key=lambda r: r["trees"])

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in sizes:
            stage = make_forest(tmp, n)
            common = ["--stage", stage, "--frames", args.frames, "--res", *res, "--bake-dir", tmp / f"bake_{n}"]
            try:
                row = {"trees": n, "measured": time.strftime("%Y-%m-%d %H:%M"),
                       "bake": run_child("--child", "bake", *common)}
                if n == sizes[0]:
                    run_child("--child", "warm", *common)
                imp = run_child("--child", "impostor", *common)
            except SystemExit as exc:           # recorded, and the forests measured so far kept
                print(f"{n} trees: failed: {str(exc)[-300:]}", flush=True)
                failed.append({"trees": n, "error": str(exc)[-2000:]})
                continue
            row["impostor"] = {"once_seconds": imp["once_seconds"], "peak_rss_mb": imp["peak_rss_mb"],
                               "frames": imp["frames"],
                               "mean_seconds": float(np.mean([v["seconds"] for v in imp["frames"].values()]))}
            if n in ref_sizes:
                try:
                    ref = run_child("--child", "volume", *common)
                except SystemExit as exc:
                    print(f"{n} trees: reference failed: {str(exc)[-300:]}", flush=True)
                    failed.append({"trees": n, "method": "volume", "error": str(exc)[-2000:]})
                    ref = None
            if n in ref_sizes and ref is not None:
                # a frame's camera pass (and its scene) apart from the light it made: the
                # light of what the frames newly see, summed over them, is light_seconds
                row["volume"] = {"light_seconds": ref["light_seconds"], "peak_rss_mb": ref["peak_rss_mb"],
                                 "sky_shadows": _reference_dome(),
                                 "frames": ref["frames"],
                                 "lit_instances": max(v["lit_instances"] for v in ref["frames"].values()),
                                 "mean_seconds": float(np.mean([v["scene_seconds"] + v["camera_seconds"]
                                                                for v in ref["frames"].values()]))}
            forests.append(row)
            _write(res, frames, rows(), failed)      # after every forest: a long run interrupted keeps its figures
            print(f"{n} trees: bake {row['bake']['bake_seconds']:.1f} s, impostor {row['impostor']['mean_seconds']:.3f} "
                  f"s a frame ({row['impostor']['peak_rss_mb']:.0f} MB)"
                  + (f", reference {row['volume']['mean_seconds']:.2f} s a frame, light {row['volume']['light_seconds']:.1f} s "
                     f"({row['volume']['peak_rss_mb']:.0f} MB)" if "volume" in row else ""), flush=True)
    result = _write(res, frames, rows(), failed)
    print(f"impostor at {result['forests'][-1]['trees']} trees vs {result['forests'][0]['trees']}: "
          f"{result['impostor_time_ratio']:.2f}x the time a frame (target <= 3), {result['impostor_rss_ratio']:.2f}x "
          f"the peak RSS (target <= 2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
