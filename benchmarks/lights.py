"""A fill light on the sample forest: what each DistantLight costs the impostors and what it buys.

    .venv/bin/python benchmarks/lights.py [--frames 1,80] [--res 640 360] [--repeats 3]

The sample forest (its key sun and dome) and the same forest with a warm fill
DistantLight added (a layer over it: a quarter of the key's irradiance, 120
degrees round from it in azimuth, 35 degrees up). In one process, for both
stages: the bake of the whole shot (every view the camera path asks for; a
warm-up bake of one tree at 16^2 first, which compiles, not measured), then
the blend impostor's frames (plugins/impostor/shot.Shot as `sylva render` runs it; each
frame rendered once to warm, then `--repeats` rounds, the two stages in
alternating order). FLIP of each frame against the volume reference of the
stage with the fill (the volume delegate at its defaults, cached in
benchmarks/.cache/lights), for the frame with the fill's light pass and for
the frame without it (the forest's own impostor frame: what the impostors drew
before they rendered more than the key sun). Writes
benchmarks/results/lights.json; the last lines give each side's bake seconds,
frame seconds and FLIP, and the fill's cost as ratios.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"
CACHE = ROOT / "benchmarks" / ".cache" / "lights"
FILL = {"share": 0.25, "azimuth_turn": 120.0, "elevation": 35.0, "color": (1.0, 0.85, 0.7)}


def say(msg: str) -> None:
    print(f"lights: {msg}", file=sys.stderr, flush=True)


def fill_stage(folder: Path) -> Path:
    """A layer over the forest that adds the fill DistantLight (FILL)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from sylva.scene import scene_index

    base = Usd.Stage.Open(str(STAGE))
    key = scene_index.read_scene(base, 1.0)
    d = np.asarray(key.sun.direction, np.float64)
    az = math.atan2(d[1], d[0]) + math.radians(FILL["azimuth_turn"])
    el = math.radians(FILL["elevation"])
    to_sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], to_sun)
    right /= np.linalg.norm(right)
    up = np.cross(to_sun, right)
    key_prim = next(p for p in base.Traverse() if p.IsA(UsdLux.DistantLight))
    key_light = UsdLux.DistantLight(key_prim)
    path = folder / "forest_fill.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append(str(STAGE))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(base))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(base))
    if base.HasAuthoredTimeCodeRange():
        stage.SetStartTimeCode(base.GetStartTimeCode())
        stage.SetEndTimeCode(base.GetEndTimeCode())
    light = UsdLux.DistantLight.Define(stage, "/BenchFill")
    rows = [list(right) + [0.0], list(up) + [0.0], list(to_sun) + [0.0], [0.0, 0.0, 0.0, 1.0]]
    UsdGeom.Xformable(light).AddTransformOp().Set(Gf.Matrix4d(rows))
    light.CreateIntensityAttr(float(key_light.GetIntensityAttr().Get()) * FILL["share"])
    exposure = key_light.GetExposureAttr().Get()
    if exposure:
        light.CreateExposureAttr(float(exposure))
    light.CreateColorAttr(Gf.Vec3f(*FILL["color"]))
    for name in ("inputs:angle", "inputs:normalize", "inputs:enableColorTemperature", "inputs:colorTemperature"):
        attr = key_prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            light.GetPrim().CreateAttribute(name, attr.GetTypeName()).Set(attr.Get())
    stage.GetRootLayer().Save()
    return path


def reference(stage_path: Path, frames, res) -> dict:
    """The volume reference of a stage's frames (defaults), cached by code and stage."""
    from sylva.io import bakecache, imageio
    from sylva.render import volume
    from sylva.scene import scene_index

    key = hashlib.sha256(json.dumps([bakecache.pixel_sources_hash(bake=False), stage_path.read_text(),
                                     STAGE.read_text(), list(res), list(frames)]).encode()).hexdigest()[:16]
    folder = CACHE / f"ref-{key}"
    out = {}
    stage = scene_index.open_stage(stage_path)
    for f in frames:
        path = folder / f"ref.{f:g}.exr"
        if not path.exists():
            say(f"rendering the volume reference of frame {f:g} at {res[0]}x{res[1]}: {stage_path.name}")
            scene = scene_index.read_scene(stage, f, resolution=tuple(res))
            aovs = volume.render(scene)
            folder.mkdir(parents=True, exist_ok=True)
            imageio.write_exr(path, {"color": aovs["color"]}, ("color",), {})
        ch, _ = imageio.read_exr(path)
        out[f] = np.stack([ch[c] for c in "RGB"], -1).astype(np.float32)
    return out


def bake(stage_path: Path, folder: Path, demand_cut=None, max_resolution=256) -> float:
    """Bake every tree the stage's whole shot asks for into folder; seconds."""
    from sylva import registry
    from sylva.io import bakecache
    from sylva.jobs import bake as bake_mod
    from sylva.scene import scene_index

    if folder.exists():
        shutil.rmtree(folder)
    stage = scene_index.open_stage(stage_path)
    scene, grid, demands = bake_mod.analyse(stage, bake_mod.frames_of(stage, None))
    plugin = registry.load("bake", "stage")
    context = plugin.BakeContext(scene=scene, grid=grid, bake_dir=folder, max_resolution=max_resolution)
    t0 = time.perf_counter()
    for d in demands[:demand_cut]:
        plugin.run(context, d)
    seconds = time.perf_counter() - t0
    bakecache.write_overlay(bake_mod.overlay_path(stage_path, folder),
                            [(g.root, f"./{g.asset}/{g.asset}.bake.usda") for g in scene.prototypes])
    return seconds


def timed_rows(shots: dict, images: dict, frames, repeats: int, ref: dict, bake_s: dict, flip_key: str) -> dict:
    """Each stage's row: its bake seconds, its frames' median seconds over
    `repeats` rounds (the stages in alternating order each round, every frame
    warmed before: images holds the warm frames' colour), and their FLIP
    against ref (under flip_key) with its mean."""
    from sylva.tools import metrics

    names = list(shots)
    seconds = {name: {f: [] for f in frames} for name in names}
    for r in range(repeats):
        for f in frames:
            for name in (names if r % 2 == 0 else names[::-1]):
                t0 = time.perf_counter()
                shots[name].render(f)
                seconds[name][f].append(time.perf_counter() - t0)
    rows = {}
    for name in names:
        flips = {f"{f:g}": metrics.flip(np.asarray(images[name][f], np.float32), ref[f]) for f in frames}
        rows[name] = {"bake_seconds": bake_s[name],
                      "frame_seconds": {f"{f:g}": statistics.median(seconds[name][f]) for f in frames},
                      "frame_seconds_all": {f"{f:g}": seconds[name][f] for f in frames},
                      flip_key: flips, "flip_mean": float(np.mean(list(flips.values())))}
    return rows


def second_over_first(rows: dict, names, frames) -> dict:
    """The second stage's bake, frames and FLIP over the first's."""
    a, b = rows[names[0]], rows[names[1]]
    return {"bake": b["bake_seconds"] / a["bake_seconds"],
            "frame": {f"{f:g}": b["frame_seconds"][f"{f:g}"] / a["frame_seconds"][f"{f:g}"] for f in frames},
            "flip": b["flip_mean"] / a["flip_mean"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="1,80")
    ap.add_argument("--res", type=int, nargs=2, default=(640, 360))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    import sylva  # noqa: F401
    from sylva.plugins.impostor.shot import Shot

    frames = [float(f) for f in args.frames.split(",")]
    res = tuple(args.res)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        stages = {"key and dome": STAGE, "key, fill and dome": fill_stage(tmp)}
        ref = reference(stages["key, fill and dome"], frames, res)
        for name, path in stages.items():       # compiles the bake's kernels, not measured
            bake(path, tmp / "warm" / str(len(name)), demand_cut=1, max_resolution=16)
        bake_s = {}
        for r, name in enumerate(stages):
            say(f"baking the shot: {name}")
            bake_s[name] = bake(stages[name], tmp / f"bake{r}")
        shots = {name: Shot(path, tmp / f"bake{r}", emit_dir=tmp / "emit", resolution=res, say=lambda m: None)
                 for r, (name, path) in enumerate(stages.items())}
        images = {name: {f: shot.render(f)[0]["color"] for f in frames} for name, shot in shots.items()}   # warm
        names = list(stages)
        rows = timed_rows(shots, images, frames, args.repeats, ref, bake_s, "flip_against_fill_reference")
    ratios = second_over_first(rows, names, frames)
    result = {"stage": str(STAGE.relative_to(ROOT)), "fill": FILL, "resolution": list(res), "frames": frames,
              "repeats": args.repeats, "method": "impostor (blend)", "rows": rows, "fill_over_key": ratios,
              "commit": _commit(), "date": time.strftime("%Y-%m-%d")}
    out = ROOT / "benchmarks" / "results" / "lights.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    for name, r in rows.items():
        per = ", ".join(f"frame {f} {s:.3f} s" for f, s in r["frame_seconds"].items())
        print(f"{name:20} bake {r['bake_seconds']:6.1f} s  {per}  FLIP against the fill's reference "
              f"{r['flip_mean']:.4f}")
    print(f"the fill costs {ratios['bake']:.2f}x the bake and "
          + ", ".join(f"{v:.2f}x frame {f}" for f, v in ratios['frame'].items())
          + f"; its light pass takes the FLIP to {ratios['flip']:.2f}x that of the frame without it")
    return 0


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())
