"""The sample forest at 1280x720: each impostor mode against the reference, in one run.

    .venv/bin/python benchmarks/forest.py [--spread 1,20,40,55,70,80,100,120] [--shot 41:64]
                                          [--modes blend,paper,paper-gather,paper-reuse,
                                                   blend-octahedral,paper-octahedral] [--lods 1]

Two runs of frames of sample_stages/forest.usda: frames spread over the shot,
and a real shot of consecutive frames. Every (method, run) renders in its own
child process, so each has its own peak RSS: the reference (`--method
volume`) and the impostor in each mode at each LOD target, in memory, frame by
frame as `sylva render` runs it (shot.Shot). The bake is made once, apart
(its seconds reported). Every child warms the kernels' JIT on an 8x8 render
of the same stage first; the once-per-shot costs (the reference's light pass;
the impostor's stage, bakes, packing and shadow maps, with its first frame)
are reported apart, then every frame of the run is timed whole (reading its
scene included). Per frame: seconds per phase, FLIP / PSNR / SSIM against the
reference frame of the same run, and on the consecutive run the popping: the
mean absolute change from the frame before, impostor minus reference (0 when
the impostor changes exactly as the reference does).

Modes (VARIANTS): `blend` (the default, per-pixel view blending), `paper`
(the paper's per-frame view textures: the forward splat, textures shared by
views within view_error 0.25 texel of parallax), `paper-gather` (the same with
the gather warp) and `paper-reuse` (the splat with view_error 2 texels: more
textures shared between instances and taken from earlier frames), and
`auto-0.075` / `auto-0.045` / `auto-0.035` / `auto-0.03`: the auto method
(method/auto.py) at those error budgets, its near trees volume-rendered (the once-per-shot light of the
trees it draws as volumes made as frames ask for it, so counted in the frame
that makes it); `blend-octahedral` / `paper-octahedral`: the two modes on a bake of the
octahedral layout (sylva:forest:bakeLayout, OCTAHEDRAL_SIZE = 8 nodes a side:
the shot's demand then asks for about as many tiles as of the azel 30 x 30
grid, at the same tile size; each layout's bake is made once, apart, its
tiles, texels, bytes and seconds reported).

Writes benchmarks/results/forest.json and the speed/accuracy chart forest.png;
the last line states speedup, FLIP and popping per mode.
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"
# variant -> (impostor mode, impostor delegate settings, bake layout)
VARIANTS = {"blend": ("blend", {}, "azel"), "paper": ("paper", {}, "azel"),
            "paper-gather": ("paper", {"warp": "gather"}, "azel"), "paper-reuse": ("paper", {"view_error": 2.0}, "azel"),
            "blend-octahedral": ("blend", {}, "octahedral"), "paper-octahedral": ("paper", {}, "octahedral"),
            # the auto method (blend impostors, near trees volume-rendered) at a default and a quality budget
            "auto-0.075": ("blend", {}, "azel"), "auto-0.045": ("blend", {}, "azel"),
            "auto-0.035": ("blend", {}, "azel"), "auto-0.03": ("blend", {}, "azel")}


def _budget(name: str):
    """The error budget of an auto variant (auto-B), else None."""
    return float(name.split("-", 1)[1]) if name.startswith("auto-") else None


def _auto(name: str):
    """Shot's `auto` argument for a variant: the request of its budget, or None."""
    budget = _budget(name)
    if budget is None:
        return None
    from sylva.method import auto

    return lambda scene: auto.Request(budget, auto.ErrorModel.load())


# 8 x 8 octahedral nodes: the sample shot's demand asks for 461 tiles of them against 469
# of the azel 30 x 30 grid, at the same tile size (9 x 9: 530): about equal texel budgets
OCTAHEDRAL_SIZE = 8


def layout_stage(root: Path, layout: str) -> Path:
    """The sample forest with its bake layout set (a layer over it in root,
    with the sample's stage metadata: time range, up axis, render settings),
    or the sample itself (azel)."""
    if layout == "azel":
        return STAGE
    from pxr import Sdf

    path = root / f"forest_{layout}.usda"
    src = Sdf.Layer.FindOrOpen(str(STAGE))
    layer = Sdf.Layer.CreateNew(str(path))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "upAxis", "metersPerUnit",
                "renderSettingsPrimPath", "defaultPrim"):
        if src.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
    layer.subLayerPaths.append(str(STAGE))
    forest = Sdf.CreatePrimInLayer(layer, "/World/Forest")
    forest.specifier = Sdf.SpecifierOver
    attr = Sdf.AttributeSpec(forest, "sylva:forest:bakeLayout", Sdf.ValueTypeNames.Token, variability=Sdf.VariabilityUniform)
    attr.default = layout
    size = Sdf.AttributeSpec(forest, "sylva:forest:octahedralSize", Sdf.ValueTypeNames.Int)
    size.default = OCTAHEDRAL_SIZE
    layer.Save()
    return path


def _variant(name: str):
    if name not in VARIANTS:
        raise SystemExit(f"--modes: {name!r} is not one of {', '.join(VARIANTS)}")
    return VARIANTS[name]


def _frames(spec: str) -> list[float]:
    import sylva  # noqa: F401
    from sylva.io import framespec

    return framespec.parse_frames(spec)


def child(method: str, frames: list[float], out: Path, bake_dir: Path, lod: float, stage_path: Path) -> None:
    """Render the frames with one method; print one JSON line of timings."""
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.cache import Cache
    from sylva.io import imageio
    from sylva.plugins.impostor import shot
    from sylva.scene import scene_index

    report = {"method": method, "frames": {}}
    if method == "volume":
        delegate = registry.load("volume", "delegate")
        stage = scene_index.open_stage(STAGE)
        delegate.render(scene_index.read_scene(stage, frames[0], resolution=(8, 8)), {})   # JIT warm-up
        light = Cache.unbounded()   # the job's cache: the warm-up's light is not in it, so it is measured afresh
        t0 = time.perf_counter()
        stage = scene_index.open_stage(STAGE)
        delegate.prepare(scene_index.read_scene(stage, frames[0]), cache=light)   # the fixed sun's light, once
        report["once_seconds"] = time.perf_counter() - t0
        for f in frames:
            t0 = time.perf_counter()
            scene = scene_index.read_scene(stage, f)
            t1 = time.perf_counter()
            aovs = delegate.render(scene, {}, cache=light)
            t2 = time.perf_counter()
            report["frames"][str(f)] = {"seconds": t2 - t0, "scene_seconds": t1 - t0, "render_seconds": t2 - t1}
            imageio.write_exr(out / f"{method}.{int(f):04d}.exr", aovs, ("color",))
    else:
        mode, settings, _ = _variant(method)
        shot.Shot(stage_path, bake_dir, mode=mode, lod_target=lod, resolution=(8, 8), say=lambda m: None,
                  delegate_settings=settings, auto=_auto(method)).render(frames[0])
        t0 = time.perf_counter()
        job = shot.Shot(stage_path, bake_dir, mode=mode, lod_target=lod, say=lambda m: None,
                        delegate_settings=settings, auto=_auto(method))
        job.render(frames[0])
        report["once_seconds"] = time.perf_counter() - t0
        for f in frames:
            t0 = time.perf_counter()
            aovs, timings = job.render(f)
            report["frames"][str(f)] = {"seconds": time.perf_counter() - t0, **timings}
            if _budget(method) is not None:
                stats = aovs.get("stats", {})
                report["frames"][str(f)].update({k: stats[k] for k in ("volume_trees", "auto_predicted",
                                                                        "auto_reference") if k in stats})
            imageio.write_exr(out / f"{method}-{lod:g}.{int(f):04d}.exr", aovs, ("color",))
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(report))


def warm_child(modes: list[str], bake_dir: Path, stage_path: Path) -> None:
    """Compile every kernel the measured children run into numba's cache, in a
    process of its own: each measured child then loads them the same way, and
    no child's time or peak RSS includes a compilation (an edited kernel
    source would otherwise be compiled by whichever child comes first)."""
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.plugins.impostor import shot
    from sylva.scene import scene_index

    delegate = registry.load("volume", "delegate")
    delegate.render(scene_index.read_scene(scene_index.open_stage(STAGE), 1.0, resolution=(8, 8)), {})
    for name in modes:
        mode, settings, _ = _variant(name)
        shot.Shot(stage_path, bake_dir, mode=mode, resolution=(8, 8), say=lambda m: None,
                  delegate_settings=settings, auto=_auto(name)).render(1.0)
    print(json.dumps({"warmed": modes}))


def bake_child(bake_dir: Path, stage_path: Path) -> None:
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.jobs import bake
    from sylva.scene import scene_index

    delegate = registry.load("volume", "delegate")      # the bake's kernels are the reference's: warm them
    delegate.render(scene_index.read_scene(scene_index.open_stage(STAGE), 1.0, resolution=(8, 8)), {})
    t0 = time.perf_counter()
    results = bake.bake(stage_path, None, bake_dir=bake_dir, out=lambda m: None)
    seconds = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in bake_dir.rglob("*.exr"))
    print(json.dumps({"bake_seconds": seconds, "bake_bytes": size, "tiles": sum(r.tiles for r in results),
                      "texels": sum(r.tiles * r.resolution ** 2 for r in results),
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def run_child(*argv):
    proc = subprocess.run([sys.executable, __file__, *map(str, argv)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"child {argv[:2]} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def rgb(path: Path) -> np.ndarray:
    from sylva.io import imageio

    ch = imageio.read_exr(path)[0]
    return np.stack([ch[c] for c in "RGB"], -1)


def measure_run(name, frames, out, settings):
    """One run's rows per setting: {setting: {"rows": [...], "once_seconds", "peak_rss_mb"}}."""
    from sylva.tools import metrics

    run_dir = out / name
    run_dir.mkdir()
    spec = ",".join(f"{f:g}" for f in frames)
    ref = run_child("--child", "volume", "--frames", spec, "--out", run_dir, "--bake-dir", out / "bake-azel",
                    "--lod", 1)
    result = {"volume": {"once_seconds": ref["once_seconds"], "peak_rss_mb": ref["peak_rss_mb"],
                         "rows": [{"frame": f, **ref["frames"][str(f)]} for f in frames]}}
    refs = {f: rgb(run_dir / f"volume.{int(f):04d}.exr") for f in frames}
    for mode, lod in settings:
        layout = VARIANTS[mode][2]
        imp = run_child("--child", mode, "--frames", spec, "--out", run_dir, "--bake-dir", out / f"bake-{layout}",
                        "--lod", lod, "--stage", layout_stage(out, layout))
        rows, previous = [], None
        for f in frames:
            img = rgb(run_dir / f"{mode}-{lod:g}.{int(f):04d}.exr")
            m = metrics.compare(img, refs[f])
            t, tr = imp["frames"][str(f)], ref["frames"][str(f)]
            row = {"frame": f, **{k: v for k, v in t.items()}, "impostor_seconds": t["seconds"],
                   "reference_seconds": tr["seconds"], "speedup": tr["seconds"] / t["seconds"], "flip": m["flip"],
                   "psnr": m["psnr"], "ssim": m["ssim"], "contrast_ratio": m["contrast_ratio"]}
            if previous is not None and f - previous[0] == 1:
                change = float(np.abs(img - previous[1]).mean())
                ref_change = float(np.abs(refs[f] - refs[previous[0]]).mean())
                row["popping"] = change - ref_change
            rows.append(row)
            previous = (f, img)
        result[f"{mode}-{lod:g}"] = {"once_seconds": imp["once_seconds"], "peak_rss_mb": imp["peak_rss_mb"],
                                     "variant": mode, "impostor_mode": VARIANTS[mode][0],
                                     "settings": VARIANTS[mode][1], "layout": VARIANTS[mode][2], "lod": lod,
                                     "rows": rows}
    return result


def summarise(run: dict) -> dict:
    ref_rows = run["volume"]["rows"]
    out = {}
    for key, s in run.items():
        if key == "volume":
            continue
        rows = s["rows"]
        pops = [r["popping"] for r in rows if "popping" in r]
        out[key] = {"speedup": sum(r["reference_seconds"] for r in rows) / sum(r["impostor_seconds"] for r in rows),
                    "mean_flip": float(np.mean([r["flip"] for r in rows])),
                    "max_flip": float(np.max([r["flip"] for r in rows])),
                    "mean_psnr": float(np.mean([r["psnr"] for r in rows])),
                    "mean_ssim": float(np.mean([r["ssim"] for r in rows])),
                    "mean_contrast_ratio": float(np.mean([r["contrast_ratio"] for r in rows])),
                    "mean_seconds": float(np.mean([r["impostor_seconds"] for r in rows])),
                    "mean_phase_seconds": {k: float(np.mean([r.get(k, 0.0) for r in rows])) for k in
                                           ("scene_seconds", "synthesis_seconds", "prepare_seconds",
                                            "render_seconds", "write_emit_seconds")},
                    "popping": float(np.mean(pops)) if pops else None,
                    "popping_abs": float(np.mean(np.abs(pops))) if pops else None,
                    "once_seconds": s["once_seconds"], "peak_rss_mb": s["peak_rss_mb"],
                    "variant": s["variant"], "impostor_mode": s["impostor_mode"], "settings": s["settings"],
                    "layout": s["layout"],
                    "lod": s["lod"]}
        if "volume_trees" in rows[0] or _budget(s["variant"]) is not None:
            out[key].update(mean_volume_trees=float(np.mean([r.get("volume_trees", 0) for r in rows])),
                            reference_frames=int(sum(bool(r.get("auto_reference")) for r in rows)),
                            budget=_budget(s["variant"]))
        if "view_textures" in rows[0]:
            made = [r["view_textures"] - r["view_textures_reused"] for r in rows]
            out[key].update(mean_view_textures=float(np.mean([r["view_textures"] for r in rows])),
                            mean_view_textures_made=float(np.mean(made)))
    out["volume"] = {"mean_seconds": float(np.mean([r["seconds"] for r in ref_rows])),
                     "once_seconds": run["volume"]["once_seconds"], "peak_rss_mb": run["volume"]["peak_rss_mb"]}
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spread", default="1,20,40,55,70,80,100,120")
    ap.add_argument("--shot", default="41:64")
    ap.add_argument("--modes", default=",".join(VARIANTS))
    ap.add_argument("--lods", default="1")
    ap.add_argument("--child")
    ap.add_argument("--frames")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--bake-dir", type=Path)
    ap.add_argument("--lod", type=float, default=1.0)
    ap.add_argument("--stage", type=Path, default=STAGE)
    args = ap.parse_args()
    if args.child == "bake":
        bake_child(args.bake_dir, args.stage)
        return 0
    if args.child == "warm":
        warm_child(args.modes.split(","), args.bake_dir, args.stage)
        return 0
    if args.child:
        child(args.child, [float(f) for f in args.frames.split(",")], args.out, args.bake_dir, args.lod, args.stage)
        return 0
    modes = [m for m in args.modes.split(",") if m]
    for m in modes:
        _variant(m)
    lods = [float(x) for x in args.lods.split(",") if x]
    settings = [(m, lod) for m in modes for lod in lods]
    runs = {"spread": _frames(args.spread), "shot": _frames(args.shot)}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        layouts = ["azel", *sorted({VARIANTS[m][2] for m in modes} - {"azel"})]
        bakes = {}
        for layout in layouts:      # one bake per layout (the reference's light kernels are warmed by the first)
            stage = layout_stage(out, layout)
            bakes[layout] = run_child("--child", "bake", "--bake-dir", out / f"bake-{layout}", "--stage", stage)
            group = [m for m in modes if VARIANTS[m][2] == layout]
            if group:
                run_child("--child", "warm", "--modes", ",".join(group), "--bake-dir", out / f"bake-{layout}",
                          "--stage", stage)
        bake = bakes["azel"]
        measured = {name: measure_run(name, frames, out, settings) for name, frames in runs.items()}
    summary = {name: summarise(run) for name, run in measured.items()}
    combined = {}
    for key in summary["spread"]:
        if key == "volume":
            continue
        rows = measured["spread"][key]["rows"] + measured["shot"][key]["rows"]
        combined[key] = {"speedup": sum(r["reference_seconds"] for r in rows) / sum(r["impostor_seconds"] for r in rows),
                         "mean_flip": float(np.mean([r["flip"] for r in rows]))}
    result = {"stage": "sample_stages/forest.usda", "resolution": "1280x720", "runs": runs, "bake": bake,
              "bakes": bakes,
              "measured": measured, "summary": summary, "combined": combined,
              "target": {"speedup": 30, "flip_over_paper": 0.005}}
    res = ROOT / "benchmarks" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "forest.json").write_text(json.dumps(result, indent=2) + "\n")
    from sylva.jobs.compare import chart

    sweeps = {f"{key} ({name})": measured[name][key]["rows"] for name in runs for key in measured[name]
              if key != "volume"}
    ref_rows = [{"reference_seconds": r["seconds"]} for name in runs for r in measured[name]["volume"]["rows"]]
    chart(ref_rows, sweeps, res / "forest.png", "Sylva: speed against accuracy, sample forest (1280x720, 2 cores)")
    for layout, bk in bakes.items():
        print(f"bake ({layout}) {bk['bake_seconds']:.1f} s once, {bk['tiles']} tiles, {bk['texels'] / 1e6:.1f} M texels "
              f"({bk['bake_bytes'] / 1e6:.1f} MB)")
    for name in runs:
        v = summary[name]["volume"]
        print(f"[{name}] reference: {v['mean_seconds']:.2f} s a frame, light {v['once_seconds']:.1f} s once, "
              f"peak RSS {v['peak_rss_mb']:.0f} MB")
        for key, s in summary[name].items():
            if key == "volume":
                continue
            ph = s["mean_phase_seconds"]
            pop = f", popping {s['popping']:+.4f} (|.| {s['popping_abs']:.4f})" if s["popping"] is not None else ""
            print(f"[{name}] {key}: {s['mean_seconds']:.3f} s a frame (scene {ph['scene_seconds']:.3f}, synthesis "
                  f"{ph['synthesis_seconds']:.3f}, prepare {ph['prepare_seconds']:.3f}, render "
                  f"{ph['render_seconds']:.3f}), first frame and once-per-shot {s['once_seconds']:.2f} s, speedup "
                  f"{s['speedup']:.1f}x, FLIP mean {s['mean_flip']:.3f} max {s['max_flip']:.3f}{pop}, "
                  f"peak RSS {s['peak_rss_mb']:.0f} MB")
    last = "; ".join(
        f"{key}: speedup {summary['spread'][key]['speedup']:.1f}x / {summary['shot'][key]['speedup']:.1f}x, FLIP "
        f"{summary['spread'][key]['mean_flip']:.3f} / {summary['shot'][key]['mean_flip']:.3f}, popping "
        f"{summary['shot'][key]['popping']:+.4f}" for key in combined)
    print(f"forest (spread / shot): {last} (target: 30x both runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
