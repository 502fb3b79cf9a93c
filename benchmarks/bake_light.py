"""The bake's light: what each way of lighting the baked views costs and what it buys.

    .venv/bin/python benchmarks/bake_light.py [--repeats 1] [--frames 1,40,41,80,81,120]

The bake renders every view of every tree with the volume delegate at the
bake's own settings (plugins/bake BakeContext.settings). This bakes the sample
forest's whole shot (frames 1:120 at 1280x720, the demand `sylva render`
bakes) once per setting, in one process, the settings interleaved (each round
in the other order) after a warm-up bake of every setting at 16^2 tiles
(compiles, not measured), and renders the impostor frames of each bake in the
same process (plugins/impostor/shot.Shot, blend mode, the forest's LOD). FLIP of each
frame against the converged reference of benchmarks/frontier.py (its cache,
rendered if missing). Settings: the sun hybrid (a shadow ray from each sample
that the view sees lit, the grid elsewhere) at step 0.5 (the bake before
2026-12-24), the sun from the per-voxel grid at step 0.5, and at step 1 (the
bake's default now). Writes benchmarks/results/bake_light.json; the last lines
state each setting's bake seconds and mean FLIP and the ratios to the hybrid
bake.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import frontier  # noqa: E402  (the reference and its cache)

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"
SETTINGS = {
    "hybrid sun, step 0.5": {"step": 0.5, "light_step": 0.0, "sun_shadows": "hybrid", "sky_shadows": "grid"},
    "grid sun, step 0.5": {"step": 0.5, "light_step": 0.0, "sun_shadows": "grid", "sky_shadows": "grid"},
    "grid sun, step 1": {"step": 1.0, "light_step": 0.0, "sun_shadows": "grid", "sky_shadows": "grid"},
}


def bake(plugin, scene, grid, demands, folder: Path, settings: dict, max_resolution=256) -> float:
    """Bake every tree of the demand into folder with these settings; seconds."""
    from sylva.io import bakecache

    if folder.exists():
        shutil.rmtree(folder)
    context = plugin.BakeContext(scene=scene, grid=grid, bake_dir=folder, settings=dict(settings),
                                 max_resolution=max_resolution)
    t0 = time.perf_counter()
    for d in demands:
        plugin.run(context, d)
    bakecache.write_overlay(folder / f"{STAGE.stem}.bake.usda", [(g.root, f"./{g.asset}/{g.asset}.bake.usda")
                                                                 for g in scene.prototypes])
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--frames", default="1,40,41,80,81,120")
    args = ap.parse_args()
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.jobs import bake as bake_mod
    from sylva.plugins.impostor.shot import Shot
    from sylva.scene import scene_index
    from sylva.tools import metrics

    frames = [float(f) for f in args.frames.split(",")]
    plugin = registry.load("bake", "stage")
    stage = scene_index.open_stage(STAGE)
    scene, grid, demands = bake_mod.analyse(stage, bake_mod.frames_of(stage, None))
    forest = frontier.STAGES["forest"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = frontier.reference(tmp, forest, forest.error_frames, 0)
        missing = [f for f in frames if f"{f:g}" not in ref["files"]]
        if missing:
            raise SystemExit(f"--frames {missing}: not among the reference's frames {forest.error_frames}")
        for s in SETTINGS.values():               # compiles every variant's kernels, not measured
            bake(plugin, scene, grid, demands[:1], tmp / "warm", s, max_resolution=16)
        seconds = {name: [] for name in SETTINGS}
        names = list(SETTINGS)
        for r in range(args.repeats):
            for name in (names if r % 2 == 0 else names[::-1]):
                seconds[name].append(bake(plugin, scene, grid, demands, tmp / name.replace(" ", "_").replace(",", ""),
                                          SETTINGS[name]))
                print(f"bake_light: {name}: round {r + 1}: {seconds[name][-1]:.1f} s", file=sys.stderr)
        rows = {}
        for name in names:
            folder = tmp / name.replace(" ", "_").replace(",", "")
            shot = Shot(STAGE, folder, emit_dir=tmp / "emit", say=lambda m: None)
            flips = []
            for f in frames:
                aovs, _ = shot.render(f)
                flips.append(metrics.flip(np.asarray(aovs["color"], np.float32), frontier.rgb(Path(ref["files"][f"{f:g}"]))))
            rows[name] = {"settings": SETTINGS[name], "bake_seconds": seconds[name],
                          "bake_seconds_median": statistics.median(seconds[name]),
                          "flip": dict(zip((f"{f:g}" for f in frames), flips)), "flip_mean": float(np.mean(flips)),
                          "flip_max": float(np.max(flips))}
    base = rows[names[0]]
    for r in rows.values():
        r["bake_speedup_vs_hybrid"] = base["bake_seconds_median"] / r["bake_seconds_median"]
        r["flip_ratio_vs_hybrid"] = r["flip_mean"] / base["flip_mean"]
    result = {"stage": str(STAGE.relative_to(ROOT)), "bake_frames": "1:120", "resolution": list(forest.resolution),
              "frames": frames, "repeats": args.repeats, "default": "grid sun, step 1", "settings": rows,
              "commit": frontier._commit(),
              "date": time.strftime("%Y-%m-%d")}
    out = ROOT / "benchmarks" / "results" / "bake_light.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    for name, r in rows.items():
        print(f"{name:20} bake {r['bake_seconds_median']:6.1f} s ({r['bake_speedup_vs_hybrid']:.2f}x the hybrid bake's "
              f"speed)  FLIP mean {r['flip_mean']:.4f} max {r['flip_max']:.4f} "
              f"({r['flip_ratio_vs_hybrid']:.3f}x the hybrid bake's)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
