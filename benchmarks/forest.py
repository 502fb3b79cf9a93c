"""The sample forest at 1280x720, impostor against reference, measured in one run.

    .venv/bin/python benchmarks/forest.py [--frames 1,20,40,55,70,80,100,120] [--lods 1,0.5,0.25]
                                          [--grids 15,10]

Each method runs in its own child process (so each has its own peak RSS);
both render the same frames of sample_stages/forest.usda, the impostor once
per LOD target (texels per screen pixel; 1 is the forest's setting and the
headline) with the forest's own bake grid, and once per extra bake grid
(azimuth = elevation step in degrees) at LOD target 1, each baked afresh.
Writes benchmarks/results/forest.json and the speed/accuracy chart forest.png;
the last line states the speedup and FLIP of the headline.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"


def child(method: str, frames: list[float], out: Path, lod: float = 1.0, grid: float | None = None) -> None:
    """Render the frames with one method; print one JSON line of timings.
    grid: the impostor's bake grid step in degrees (None: the forest's own)."""
    import sylva  # noqa: F401
    from sylva import bake, emit, imageio, registry, render, scene_index

    delegate = registry.load(method, "delegate")
    report = {"method": method, "frames": {}}
    # warm the JIT caches on a tiny render so compile time is not measured
    warm = scene_index.read_scene(scene_index.open_stage(STAGE), frames[0], resolution=(8, 8))
    if method == "volume":
        delegate.prepare(warm)
        delegate._light_cache.clear()    # the warm-up computed this forest's light: measure it afresh
        t0 = time.perf_counter()
        stage = scene_index.open_stage(STAGE)
        scene = scene_index.read_scene(stage, frames[0])
        delegate.prepare(scene)          # the fixed sun's light, once per forest
        report["precompute_seconds"] = time.perf_counter() - t0
    else:
        bake_dir = out / (f"bake-{grid:g}" if grid else "bake")
        t0 = time.perf_counter()
        bake.bake(STAGE, None, bake_dir=bake_dir, out=lambda m: None, az_step=grid, el_step=grid)
        report["precompute_seconds"] = time.perf_counter() - t0
        emit.emit(STAGE, f"{frames[0]:g}", bake_dir=bake_dir, emit_dir=out / f"warm-{grid}", out=lambda m: None)
        # frame by frame as `sylva render` does it: one stage, the bakes read once
        args = SimpleNamespace(stage=str(STAGE), emit_dir=str(out / f"emit-{grid}-{lod:g}"), camera=None, res=None,
                               settings=None, lod_target=lod)
        cache, stage = {}, None
    for f in frames:
        if method == "volume":
            t0 = time.perf_counter()
            scene = scene_index.read_scene(stage, f)
            aovs = delegate.render(scene, {})
            timing = {"render_seconds": time.perf_counter() - t0}
        else:
            t0 = time.perf_counter()
            stage, _ = render.emit_impostors(args, [f], out, bake_dir, cache, say=lambda m: None, stage=stage)
            t1 = time.perf_counter()
            scene = scene_index.read_scene(stage, f)
            aovs = delegate.render(scene, {})
            t2 = time.perf_counter()
            timing = {"emit_seconds": t1 - t0, "render_seconds": t2 - t1}
        imageio.write_exr(out / f"{method}-{grid}-{lod:g}.{int(f):04d}.exr", aovs, ("color",))
        report["frames"][str(f)] = timing
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(report))


def run_child(method, frames, out, lod=1.0, grid=None):
    proc = subprocess.run([sys.executable, __file__, "--child", method, "--frames", ",".join(f"{f:g}" for f in frames),
                           "--out", str(out), "--lods", f"{lod:g}", "--grids", f"{grid:g}" if grid else ""],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", default="1,20,40,55,70,80,100,120")
    ap.add_argument("--lods", default="1,0.5,0.25")
    ap.add_argument("--grids", default="15,10", help="extra bake grid steps in degrees ('' for none)")
    ap.add_argument("--child")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    frames = [float(f) for f in args.frames.split(",")]
    lods = [float(x) for x in args.lods.split(",")]
    grids = [float(x) for x in args.grids.split(",") if x.strip()]
    if args.child:
        child(args.child, frames, args.out, lods[0], grids[0] if grids else None)
        return 0
    import sylva  # noqa: F401
    from sylva import imageio, metrics

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        ref = run_child("volume", frames, out)
        sweeps = {}   # (bake grid or None: the forest's own, LOD target) -> (child report, rows)
        for grid, lod in [(None, lod) for lod in lods] + [(g, 1.0) for g in grids]:
            imp = run_child("impostor", frames, out, lod, grid)
            rows = []
            for f in frames:
                a = imageio.read_exr(out / f"impostor-{grid}-{lod:g}.{int(f):04d}.exr")[0]
                b = imageio.read_exr(out / f"volume-None-1.{int(f):04d}.exr")[0]
                m = metrics.compare(np.stack([a[c] for c in "RGB"], -1), np.stack([b[c] for c in "RGB"], -1))
                ti, tr = imp["frames"][str(f)], ref["frames"][str(f)]
                impostor_s = ti["emit_seconds"] + ti["render_seconds"]
                rows.append({"frame": f, "emit_seconds": ti["emit_seconds"], "render_seconds": ti["render_seconds"],
                             "impostor_seconds": impostor_s, "reference_seconds": tr["render_seconds"],
                             "speedup": tr["render_seconds"] / impostor_s, "flip": m["flip"], "psnr": m["psnr"],
                             "ssim": m["ssim"], "contrast_ratio": m["contrast_ratio"]})
            sweeps[grid, lod] = (imp, rows)
    mean = lambda rows, k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    def summary(imp, rows):
        return {"frames": rows, "speedup": sum(r["reference_seconds"] for r in rows) / sum(r["impostor_seconds"] for r in rows),
                "mean_flip": mean(rows, "flip"), "mean_psnr": mean(rows, "psnr"), "mean_ssim": mean(rows, "ssim"),
                "mean_contrast_ratio": mean(rows, "contrast_ratio"), "bake_seconds": imp["precompute_seconds"],
                "peak_rss_mb": imp["peak_rss_mb"]}
    head_lod = 1.0 if 1.0 in lods else lods[0]
    head = summary(*sweeps[None, head_lod])
    rows = head["frames"]
    imp = sweeps[None, head_lod][0]
    brief = lambda key: {k: v for k, v in summary(*sweeps[key]).items() if k != "frames"}  # noqa: E731
    result = {**head, "lod_target": head_lod,
              "reference_light_seconds": ref["precompute_seconds"],
              "peak_rss_mb": {"impostor": imp["peak_rss_mb"], "volume": ref["peak_rss_mb"]},
              "lod_sweep": {f"{lod:g}": brief((None, lod)) for lod in lods},
              "grid_sweep": {f"{g:g}": brief((g, 1.0)) for g in grids},
              "target": {"speedup": 30, "mean_flip": 0.1}}
    res = ROOT / "benchmarks" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "forest.json").write_text(json.dumps(result, indent=2) + "\n")
    from sylva.compare import chart

    label = lambda g, lod: (f"impostor, {lod:g} texels/pixel" if g is None  # noqa: E731
                            else f"impostor, {g:g} deg bake grid, {lod:g} texels/pixel")
    chart(rows, {label(*key): r for key, (_, r) in sweeps.items()}, res / "forest.png",
          "Sylva: speed against accuracy, sample forest (1280x720, 2 cores)")
    print(f"{'frame':>6} {'emit s':>7} {'render s':>8} {'impostor s':>10} {'reference s':>11} {'speedup':>7} "
          f"{'FLIP':>6} {'PSNR':>6}")
    for r in rows:
        print(f"{r['frame']:6g} {r['emit_seconds']:7.2f} {r['render_seconds']:8.2f} {r['impostor_seconds']:10.2f} "
              f"{r['reference_seconds']:11.2f} {r['speedup']:7.2f} {r['flip']:6.3f} {r['psnr']:6.2f}")
    print(f"bake {result['bake_seconds']:.1f} s once; reference light {result['reference_light_seconds']:.1f} s once; "
          f"peak RSS impostor {imp['peak_rss_mb']:.0f} MB, volume {ref['peak_rss_mb']:.0f} MB")
    for lod in lods:
        sw = result["lod_sweep"][f"{lod:g}"]
        print(f"LOD target {lod:g} texels/pixel: speedup {sw['speedup']:.2f}x, mean FLIP {sw['mean_flip']:.3f}, "
              f"PSNR {sw['mean_psnr']:.2f}")
    for g in grids:
        sw = result["grid_sweep"][f"{g:g}"]
        print(f"bake grid {g:g} degrees (LOD target 1): bake {sw['bake_seconds']:.1f} s, speedup {sw['speedup']:.2f}x, "
              f"mean FLIP {sw['mean_flip']:.3f}, PSNR {sw['mean_psnr']:.2f}, peak RSS {sw['peak_rss_mb']:.0f} MB")
    print(f"forest: speedup {result['speedup']:.2f}x (reference over impostor, emit + render) at mean FLIP "
          f"{result['mean_flip']:.3f} (target: 30x at FLIP <= 0.1)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
