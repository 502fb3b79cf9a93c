"""Lanterns in the sample forest: what the impostors' local-light approximation costs and buys.

    .venv/bin/python benchmarks/local_lights.py [--frames 1,80] [--res 640 360] [--repeats 3]

The sample forest (its key sun and dome) and the same forest with LANTERNS:
warm SphereLights (a layer over it), each standing on the ground between the
camera of a frame and the tree nearest it, at a fraction of the way to that
tree, so each frame sees its lantern light the ground and the trees beside it.
The impostors' bakes hold the sun's and the dome's light only, so on the
trees a lantern is their baked dome share scaled by its irradiance, and on the
ground its own patches unshadowed by the trees (scene/local_lights.ImpostorLights).

In one process: the bake of the whole shot for each stage (a warm-up bake of
one tree at 16^2 first, which compiles, not measured), then the blend
impostor's frames (plugins/impostor/shot.Shot as `sylva render` runs it; each
frame rendered once to warm, then `--repeats` rounds, the two stages in
alternating order). FLIP of each frame against the volume reference of the
stage with the lanterns (the volume delegate at its defaults, which renders
each lantern exactly: a shadow ray per sample; cached in
benchmarks/.cache/lights), for the frame with the approximation and for the
forest's own frame (the lanterns left out, as the impostors drew them
before). Writes benchmarks/results/local_lights.json and, of the last frame,
local_lights_f<N>.png (the reference, the approximation, the frame without the
lanterns, left to right); the last lines give
each side's bake and frame seconds and FLIP, and the lanterns' cost as ratios.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lights import _commit, bake, reference, second_over_first, timed_rows  # noqa: E402  (the fill benchmark's)

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"
# per lantern: the frame whose camera it stands before, how far towards the nearest tree
# (a fraction of the way), its height above the ground, radius, UsdLux intensity and colour
LANTERNS = [
    {"frame": 1.0, "towards_tree": 0.8, "height": 3.0, "radius": 0.4, "intensity": 600.0, "color": (1.0, 0.75, 0.45)},
    {"frame": 80.0, "towards_tree": 0.6, "height": 3.0, "radius": 0.4, "intensity": 600.0, "color": (1.0, 0.75, 0.45)},
]


def say(msg: str) -> None:
    print(f"local_lights: {msg}", file=sys.stderr, flush=True)


def lantern_stage(folder: Path) -> tuple[Path, list]:
    """A layer over the forest that adds LANTERNS; (its path, each lantern's world position)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from sylva.scene import scene_index

    base = Usd.Stage.Open(str(STAGE))
    path = folder / "forest_lanterns.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append(str(STAGE))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(base))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(base))
    if base.HasAuthoredTimeCodeRange():
        stage.SetStartTimeCode(base.GetStartTimeCode())
        stage.SetEndTimeCode(base.GetEndTimeCode())
    if base.GetRootLayer().pseudoRoot.HasInfo("renderSettingsPrimPath"):
        stage.GetRootLayer().pseudoRoot.SetInfo("renderSettingsPrimPath",
                                                base.GetRootLayer().pseudoRoot.GetInfo("renderSettingsPrimPath"))
    up = 2 if UsdGeom.GetStageUpAxis(base) == UsdGeom.Tokens.z else 1
    where = []
    for k, lantern in enumerate(LANTERNS):
        scene = scene_index.read_scene(base, lantern["frame"])
        eye = np.asarray(scene.camera.to_world, np.float64)[:3, 3]
        centres = np.asarray(scene.instances.to_world, np.float64)[:, :3, 3]
        tree = centres[np.argmin(np.linalg.norm(centres - eye, axis=1))]
        p = eye + lantern["towards_tree"] * (tree - eye)
        p[up] = tree[up] + lantern["height"]          # above the tree's foot: the ground there
        light = UsdLux.SphereLight.Define(stage, f"/BenchLanterns/Lantern{k + 1}")
        light.AddTranslateOp().Set(Gf.Vec3d(*map(float, p)))
        light.CreateRadiusAttr(lantern["radius"])
        light.CreateIntensityAttr(lantern["intensity"])
        light.CreateColorAttr(Gf.Vec3f(*lantern["color"]))
        where.append([float(v) for v in p])
    stage.GetRootLayer().Save()
    return path, where


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="1,80")
    ap.add_argument("--res", type=int, nargs=2, default=(640, 360))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    import sylva  # noqa: F401
    from sylva.plugins.impostor.shot import Shot
    from sylva.tools import metrics

    frames = [float(f) for f in args.frames.split(",")]
    res = tuple(args.res)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        lit, where = lantern_stage(tmp)
        stages = {"sun and dome": STAGE, "sun, dome and lanterns": lit}
        ref = reference(lit, frames, res)
        for name, path in stages.items():       # compiles the bake's kernels, not measured
            bake(path, tmp / "warm" / str(len(name)), demand_cut=1, max_resolution=16)
        bake_s = {}
        for r, name in enumerate(stages):
            say(f"baking the shot: {name}")
            bake_s[name] = bake(stages[name], tmp / f"bake{r}")
        shots = {name: Shot(path, tmp / f"bake{r}", emit_dir=tmp / "emit", resolution=res, say=lambda m: None)
                 for r, (name, path) in enumerate(stages.items())}
        images, notes = {}, set()
        for name, shot in shots.items():          # each frame once, to warm: the images measured
            images[name] = {}
            for f in frames:
                aovs = shot.render(f)[0]
                images[name][f] = aovs["color"]
                notes.update(n for n in aovs.get("notes", ()) if "Lantern" in n)
        names = list(stages)
        rows = timed_rows(shots, images, frames, args.repeats, ref, bake_s, "flip_against_lantern_reference")
        # the last frame side by side: the reference, the approximation, the lanterns left out
        from sylva.io import imageio

        last = frames[-1]
        strip = np.concatenate([ref[last], images[names[1]][last], images[names[0]][last]], axis=1)
        imageio.write_png(ROOT / "benchmarks" / "results" / f"local_lights_f{last:g}.png", strip)
        # how much the lanterns change the reference: the forest's own reference against it
        plain = reference(STAGE, frames, res)
        lantern_share = {f"{f:g}": metrics.flip(plain[f], ref[f]) for f in frames}
    ratios = second_over_first(rows, names, frames)
    result = {"stage": str(STAGE.relative_to(ROOT)), "lanterns": LANTERNS, "lantern_positions": where,
              "resolution": list(res), "frames": frames, "repeats": args.repeats, "method": "impostor (blend)",
              "rows": rows, "lanterns_over_none": ratios, "reference_flip_without_lanterns": lantern_share,
              "notes": sorted(notes),
              "commit": _commit(), "date": time.strftime("%Y-%m-%d")}
    out = ROOT / "benchmarks" / "results" / "local_lights.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    for name, r in rows.items():
        per = ", ".join(f"frame {f} {s:.3f} s" for f, s in r["frame_seconds"].items())
        print(f"{name:24} bake {r['bake_seconds']:6.1f} s  {per}  FLIP against the lanterns' reference "
              f"{r['flip_mean']:.4f}")
    print("the lanterns' own share of the reference (its FLIP without them): "
          + ", ".join(f"frame {f} {v:.4f}" for f, v in lantern_share.items()))
    print(f"the lanterns cost {ratios['bake']:.2f}x the bake and "
          + ", ".join(f"{v:.2f}x frame {f}" for f, v in ratios['frame'].items())
          + f"; the approximation takes the FLIP to {ratios['flip']:.2f}x that of the frame without them")
    return 0


if __name__ == "__main__":
    sys.exit(main())
