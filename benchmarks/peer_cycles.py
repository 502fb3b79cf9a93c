"""Blender Cycles, the renderer a user would pick instead, on Sylva's frontier.

    make bench-peer        (makes .venv-peer with bpy 5.0.1, then runs this)
    .venv/bin/python benchmarks/peer_cycles.py [--stage forest] [--samples 4,16,64,256] [--repeats 2]

The same stage, exported from Sylva's scene index (the records every Sylva
method renders from): each tree prototype as OpenVDB through Sylva's own VDB
writer (`sylva.io.vdb.write_grids`: grids density and color on the prototype's
points), every instance's matrix, the ground, the DistantLights and the
constant dome, the camera at each frame (benchmarks/peer_cycles_blender.py maps
them onto Cycles' nodes, with the model stated there). Cycles renders in the
peer environment's Python (bpy), a process per sample count, on the CPU, single
scattering (every bounce count 0), as Sylva's model.

Measured for each sample count, with and without OpenImageDenoise:
- FLIP (mean, max) against Sylva's converged reference of the frontier's error
  frames (benchmarks/frontier.py's cached references: the same files its points
  are measured against), and the mean colour ratio Cycles / Sylva: a second
  outside check of the reference beside Mitsuba (benchmarks/accuracy.py);
- seconds a frame (the frames after the first of the consecutive run; the first
  pays Cycles' scene sync), and the shot end to end: the export, the process
  with its scene build and every frame (the 24-frame run measured, the
  120-frame shot from it).

Writes benchmarks/results/cycles.json and adds the points, family "peer", to the
stage's entry in benchmarks/results/frontier.json, so the frontier chart and
tables show them beside Sylva's methods (their speed against the volume
frontier at their FLIP).

Model differences, stated: the sun is a disc of the authored angular diameter
in Cycles and a direction in Sylva (the same irradiance); Cycles estimates the
transmittance of shadow rays and the pixel's integral by Monte Carlo where Sylva
marches at fixed steps; a textured dome and local lights are not exported
(the sample stages have neither: the export stops, exit 2, if a stage has them).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import frontier  # noqa: E402

PEER_PYTHON = ROOT / ".venv-peer" / "bin" / "python"
BLENDER_SIDE = ROOT / "benchmarks" / "peer_cycles_blender.py"
RESULTS = ROOT / "benchmarks" / "results"


def export(stage_path: Path, frames, folder: Path, resolution) -> Path:
    """The stage as Cycles' side reads it (peer_cycles_blender.py): SCENE.json beside a
    .vdb per prototype and a .npy of triangles per mesh."""
    from sylva.errors import InputError
    from sylva.io import vdb
    from sylva.scene import scene_index

    stage = scene_index.open_stage(stage_path)
    scene = scene_index.read_scene(stage, float(frames[0]), resolution=resolution)
    if scene.dome is not None:
        raise InputError(f"{stage_path}: a textured dome is not exported to Cycles (constant domes only)")
    if scene.local_lights:
        raise InputError(f"{stage_path}: local lights are not exported to Cycles")
    folder.mkdir(parents=True, exist_ok=True)
    protos = []
    for k, g in enumerate(scene.prototypes):
        path = vdb.write_grids(folder / f"tree{k}.vdb", {"density": np.asarray(g.density, np.float32),
                                                        "color": np.asarray(g.color, np.float32)},
                               g.origin, g.spacing)
        protos.append({"vdb": str(path), "gamma": float(g.gamma), "prim": g.prim,
                       "anisotropy": float(g.anisotropy) if g.shading == "henyeyGreenstein" else 0.0})
    meshes = []
    for k, m in enumerate(scene.meshes):
        tri = folder / f"mesh{k}.npy"
        np.save(tri, np.asarray(m.triangles, np.float64))
        meshes.append({"triangles": str(tri), "color": [float(c) for c in m.color], "prim": m.path})
    suns = [{"direction": [float(v) for v in s.direction], "irradiance": [float(v) for v in s.irradiance],
             "angle_degrees": _angle(stage, s, frames[0])} for s in (scene.sun, *scene.other_suns)]
    cams = []
    for f, c in zip(frames, scene_index.read_cameras(stage, frames, resolution=resolution)):
        cams.append({"frame": float(f), "to_world": np.asarray(c.to_world).tolist(),
                     "focal_length": c.focal_length, "h_aperture": c.h_aperture, "v_aperture": c.v_aperture,
                     "h_offset": c.h_offset, "v_offset": c.v_offset, "near": c.near, "far": c.far,
                     "orthographic": bool(c.orthographic)})
    data = {"stage": str(stage_path), "resolution": [int(scene.camera.width), int(scene.camera.height)],
            "prototypes": protos,
            "instances": [{"prototype": int(p), "matrix": np.asarray(m).tolist()}
                          for p, m in zip(scene.instances.prototype, scene.instances.to_world)],
            "meshes": meshes, "suns": suns, "dome": {"radiance": [float(v) for v in scene.sky]}, "cameras": cams}
    out = folder / "scene.json"
    out.write_text(json.dumps(data))
    return out


def _angle(stage, sun, frame) -> float:
    """The authored angular diameter of the sun's first DistantLight (UsdLux's default 0.53)."""
    from pxr import Usd, UsdLux

    if not sun.paths:
        return 0.53
    a = UsdLux.DistantLight(stage.GetPrimAtPath(sun.paths[0])).GetAngleAttr().Get(Usd.TimeCode(frame))
    return 0.53 if a is None else float(a)


def run_cycles(scene_json: Path, frames, samples, denoise: str, out: Path, step_rate: float = 1.0) -> dict:
    """One Blender process rendering every point (sample count x denoise off/on/both)
    of the frames: its timings JSON (peer_cycles_blender.py)."""
    out.mkdir(parents=True, exist_ok=True)
    timings = out / "timings.json"
    argv = [str(PEER_PYTHON), str(BLENDER_SIDE), str(scene_json), "--samples", ",".join(str(n) for n in samples),
            "--denoise", denoise, "--frames", ",".join(f"{float(f):g}" for f in frames), "--out", str(out),
            "--timings", str(timings), "--step-rate", str(step_rate)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"cycles: Blender's side failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    info = json.loads(timings.read_text())
    info["wall_seconds"] = seconds
    info["log"] = [line for line in proc.stdout.splitlines() if line.startswith("cycles:")]
    return info


def on_frames(stage_result: dict, frames) -> list[tuple[float, float, float, str]]:
    """Each volume point of the frontier run as (FLIP mean over these frames, seconds a
    frame, seconds a shot, name): the volume frontier on the frames Cycles renders."""
    keys = {f"{float(f):g}" for f in frames}
    shot_key = stage_result["shot_keys"][-1]
    out = []
    for name, p in stage_result["points"].items():
        if p["family"] != "volume":
            continue
        if name == "volume":        # the reference itself: its error is the noise floor
            flip = stage_result["noise_floor"]
        else:
            rows = [r for r in p["error"]["rows"] if f"{float(r['frame']):g}" in keys]
            if len(rows) != len(keys):
                continue
            flip = float(np.mean([r["flip"] for r in rows]))
        out.append((flip, p["seconds_a_frame"], p[shot_key], name))
    return out


def speedups(point: dict, volume: list) -> dict:
    """The point's speed against the volume frontier at its FLIP (frontier.time_at)."""
    flip = point["error"]["mean_flip"]
    front = frontier.pareto([(f, t, n) for f, t, _, n in volume])
    front_shot = frontier.pareto([(f, s, n) for f, _, s, n in volume])
    t, beyond = frontier.time_at(flip, front)
    ts, beyond_s = frontier.time_at(flip, front_shot)
    return {"per_frame_speedup_vs_volume_frontier": t / point["seconds_a_frame"],
            "shot_speedup_vs_volume_frontier": ts / point["shot_120_seconds"],
            "volume_frontier_seconds_a_frame_at_flip": t, "volume_frontier_shot_seconds_at_flip": ts,
            "volume_frontier": [n for _, _, n in front], "beyond_volume_ladder": bool(beyond or beyond_s)}


def measure(stage: frontier.Stage, samples, denoise: str, frames, step_rate: float, res=None) -> dict:
    from sylva.tools import metrics

    resolution = tuple(res) if res else stage.resolution
    with tempfile.TemporaryDirectory(prefix="cycles-") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        scene_json = export(ROOT / stage.path, frames, tmp / "scene", resolution)
        export_seconds = time.perf_counter() - t0
        refs = None if res else frontier.reference(tmp, stage, stage.error_frames, 0)
        frontier.say(f"{stage.key}: Blender Cycles, {','.join(map(str, samples))} samples (denoise {denoise}), "
                     f"frames {','.join(f'{f:g}' for f in frames)}")
        info = run_cycles(scene_json, frames, samples, denoise, tmp / "cycles", step_rate)
        for line in info["log"]:
            frontier.say(f"{stage.key}: {line}")
        # what a shot pays once: the export, Blender's start, the scene build and its sync
        setup = export_seconds + info["import_seconds"] + info["build_seconds"] + info["warm_seconds"]
        n_run = int(stage.shot[1] - stage.shot[0] + 1)
        points = {}
        for run in info["points"]:
            name = f"cycles {run['samples']} spp" + (" denoised" if run["denoise"] else "")
            rows = []
            for row in run["frames"]:
                entry = {"frame": row["frame"], "seconds": row["seconds"]}
                if refs is not None:
                    img = frontier.rgb(Path(row["file"]))
                    ref = frontier.rgb(Path(refs["files"][f"{row['frame']:g}"]))
                    m = metrics.compare(img, ref)
                    entry.update(flip=m["flip"], psnr=m["psnr"],
                                 mean_ratio=[float(v) for v in img.mean((0, 1)) / ref.mean((0, 1))])
                rows.append(entry)
            per_frame = float(np.mean([r["seconds"] for r in rows]))
            p = {"family": "peer", "renderer": f"Blender Cycles {info['blender']} (bpy, CPU)",
                 "samples": run["samples"], "denoise": run["denoise"], "step_rate": step_rate,
                 "frames": [float(f) for f in frames], "seconds_a_frame": per_frame, "setup_seconds": setup,
                 "export_seconds": export_seconds, "scene_build_seconds": info["import_seconds"] + info["build_seconds"],
                 "sync_seconds": info["warm_seconds"],
                 f"shot_{n_run}_seconds": setup + n_run * per_frame,
                 f"shot_{stage.shot_frames}_seconds": setup + stage.shot_frames * per_frame,
                 "estimated": True, "error": {"rows": rows}}
            if refs is not None:
                p["error"].update(mean_flip=float(np.mean([r["flip"] for r in rows])),
                                  max_flip=float(np.max([r["flip"] for r in rows])),
                                  mean_ratio=[float(v) for v in np.mean([r["mean_ratio"] for r in rows], 0)])
            points[name] = p
    return {"stage": stage.path, "resolution": f"{resolution[0]}x{resolution[1]}", "frames": [float(f) for f in frames],
            "measured": time.strftime("%Y-%m-%d %H:%M"), "commit": frontier._commit(), "points": points,
            "process_seconds": info["wall_seconds"],
            "model": "single scattering (every bounce count 0); the sun a disc of its authored angle; "
                     f"volume step rate {step_rate:g}; a one-pixel box filter; persistent data"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default="forest", choices=list(frontier.STAGES))
    ap.add_argument("--samples", default="1,4,16,64", help="samples a pixel, comma-separated (default 1,4,16,64)")
    ap.add_argument("--denoise", choices=["both", "off", "on"], default="both",
                    help="OpenImageDenoise off, on, or each sample count both ways (default)")
    ap.add_argument("--frames", help="frames to render, of the stage's error frames (default: its noise-floor frames)")
    ap.add_argument("--step-rate", type=float, default=1.0, help="Cycles' volume step rate (default 1)")
    ap.add_argument("--res", nargs=2, type=int, metavar=("W", "H"),
                    help="a trial at another resolution: timed, no FLIP, nothing written to the results")
    args = ap.parse_args()
    if not PEER_PYTHON.exists():
        raise SystemExit(f"cycles: {PEER_PYTHON} is missing: make bench-peer makes it (bpy 5.0.1)")
    stage = frontier.STAGES[args.stage]
    frames = [float(f) for f in args.frames.split(",")] if args.frames else list(stage.noise_frames)
    bad = [f for f in frames if f not in stage.error_frames]
    if bad:
        raise SystemExit(f"--frames: {', '.join(f'{f:g}' for f in bad)} not among the stage's error frames "
                         f"{', '.join(f'{f:g}' for f in stage.error_frames)} (the reference's cached frames)")
    samples = [int(n) for n in args.samples.split(",") if n]
    r = measure(stage, samples, args.denoise, frames, args.step_rate, args.res)
    if args.res:
        print(json.dumps(r, indent=1))
        return 0
    front_path = RESULTS / "frontier.json"
    fr = json.loads(front_path.read_text()) if front_path.exists() else {"stages": {}, "headline": {}}
    stage_result = fr["stages"].get(args.stage)
    if stage_result is not None and stage_result["resolution"] == r["resolution"]:
        volume = on_frames(stage_result, frames)
        for p in r["points"].values():
            p.update(speedups(p, volume))
        r["against"] = {"frontier_measured": stage_result["measured"], "frontier_commit": stage_result["commit"],
                        "volume_on_frames": [{"name": n, "mean_flip": f, "seconds_a_frame": t, "shot_seconds": s}
                                             for f, t, s, n in volume]}
        stage_result["peers"] = r
        tmp = front_path.with_suffix(".part")
        tmp.write_text(json.dumps(fr, indent=1) + "\n")
        os.replace(tmp, front_path)
        frontier.plot(args.stage, stage_result, RESULTS / f"frontier_{args.stage}.png")
    out = RESULTS / "cycles.json"
    runs = json.loads(out.read_text()) if out.exists() else {}
    runs[args.stage] = r
    tmp = out.with_suffix(".part")
    tmp.write_text(json.dumps(runs, indent=1) + "\n")
    os.replace(tmp, out)
    for name, p in r["points"].items():
        e = p["error"]
        extra = (f", {p['per_frame_speedup_vs_volume_frontier']:.4f}x the volume frontier a frame, "
                 f"{p['shot_speedup_vs_volume_frontier']:.4f}x a shot") if "per_frame_speedup_vs_volume_frontier" in p else ""
        print(f"[{args.stage}] {name:24s} FLIP {e['mean_flip']:.4f} (max {e['max_flip']:.4f})  "
              f"{p['seconds_a_frame']:8.1f} s a frame  setup {p['setup_seconds']:.1f} s{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
