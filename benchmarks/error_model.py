"""Fit the auto method's error model from measured errors, and report how well it predicts.

    .venv/bin/python benchmarks/error_model.py [--res 1280 720] [--work DIR]

What it measures (one run, `sylva render` jobs as a user runs them, in this
process): the oak of sample_stages/single_tree.usda seen by the sample
forest's lens (36 mm aperture, 35 mm focal length, 1280x720) from cases of
distance (bounding radii), azimuth (on a baked view and half way between
two) and elevation, one case a frame of a stage that sublayers the single
tree and animates its camera. Each case is rendered by the reference
(`--method volume`), by the volume kernel with the grid dome (the auto
method's volume part) and by the impostor (blend) at LOD targets 1, 0.5 and
0.25 (k = 0, 1, 2 mip levels coarser). Per case and form: FLIP against the
reference per pixel, averaged over the tree's disc (its bounding sphere
projected) and over the rest of the frame, and the render seconds.

The fit (method/auto.py): f(d, k) = a_k + b d^-p by least squares on the
fit cases (p on a grid, a_k and b linear); v, the volume part's error over
its disc; volume_cost, the volume part's render seconds per screen share
against the impostor's; g, the error rate of the pixels that are not trees',
from the blend impostor's measured FLIP on the fit frames of the forest
benchmark (benchmarks/results/forest.json, the consecutive shot's first half)
less the trees' predicted share. Held out: cases at other distances,
azimuths and elevation (predicted against measured f), and the forest frames
not fitted on (the spread frames and the rest of the shot: predicted against
measured frame FLIP).

Writes plugins/impostor/error_model.json (what `--method auto` reads) and
benchmarks/results/error_model.json (every case and frame, measured and
predicted); the last line states the held-out errors.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
SINGLE = ROOT / "sample_stages" / "single_tree.usda"
FOREST = ROOT / "sample_stages" / "forest.usda"
MODEL = ROOT / "plugins" / "impostor" / "error_model.json"
RESULTS = ROOT / "benchmarks" / "results" / "error_model.json"

# (distance in bounding radii, azimuth off the oak's first baked view in degrees, elevation in degrees)
FIT = [(d, az, 12.0) for d in (1.25, 1.6, 2.2, 3.2, 5.0, 8.0, 13.0) for az in (0.0, 15.0)]
HELD_OUT = [(1.4, 7.5, 25.0), (2.7, 22.5, 25.0), (4.2, 7.5, 25.0), (10.0, 22.5, 25.0)]
LODS = (1.0, 0.5, 0.25)          # k = 0, 1, 2
FIT_FRAMES = (41, 42, 43, 44, 45, 46)


def _look_at(eye, target):
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = right, up, -f, eye   # USD row vectors
    return m


def case_stage(folder: Path, cases, centre, radius, res, aperture: float = 36.0) -> Path:
    """A stage over the single tree whose camera takes one case a frame."""
    samples = []
    for n, (d, az, el) in enumerate(cases, start=1):
        a, e = math.radians(az), math.radians(el)
        eye = np.asarray(centre) + d * radius * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a),
                                                          math.sin(e)])
        m = _look_at(eye, centre)
        rows = ", ".join("(" + ", ".join(f"{v:.10g}" for v in row) + ")" for row in m)
        samples.append(f"            {n}: ( {rows} ),")
    text = f"""#usda 1.0
(
    subLayers = [@{SINGLE}@]
    startTimeCode = 1
    endTimeCode = {len(cases)}
    framesPerSecond = 24
    timeCodesPerSecond = 24
    metersPerUnit = 1
    upAxis = "Z"
    renderSettingsPrimPath = "/Render/Settings"
)

over "Cameras"
{{
    over "orbit"
    {{
        float horizontalAperture = {aperture:.6g}
        float verticalAperture = {aperture * res[1] / res[0]:.6g}
        matrix4d xformOp:transform.timeSamples = {{
{chr(10).join(samples)}
        }}
    }}
}}
"""
    path = folder / "cases.usda"
    path.write_text(text)
    return path


def render(stage: Path, frames: str, out: Path, res, method: str, settings=(), lod=None) -> list[dict]:
    """Render the frames with one job; per frame (rgb, header)."""
    from sylva.io import imageio
    from sylva.jobs.render import RenderJob, check_job, render_frames

    job = RenderJob(stage=str(stage), frames=frames, res=tuple(res), output=str(out / "f.####.exr"), method=method,
                    delegate_setting=list(settings), lod_target=lod, bake_dir=str(out.parent / "bake"), quiet=True)
    st, fr, m, od = check_job(job)
    paths = render_frames(job, st, fr, m, od)
    result = []
    for p in paths:
        ch, attrs = imageio.read_exr(p)
        rgb = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
        timings = json.loads(attrs["sylva:timings"]) if isinstance(attrs.get("sylva:timings"), str) \
            else attrs.get("sylva:timings", {})
        result.append({"rgb": rgb, "timings": timings})
    return result


def flip_map(test, ref) -> np.ndarray:
    import flip_evaluator

    from sylva.tools.metrics import _display

    err, _, _ = flip_evaluator.evaluate(_display(ref), _display(test), "LDR", inputsRGB=True, applyMagma=False,
                                        computeMeanError=True)
    return np.asarray(err, np.float64).reshape(ref.shape[:2])


def disc_mask(cam, centre, radius) -> np.ndarray:
    """The pixels inside the projected bounding sphere (the model's disc)."""
    from sylva.method.auto import footprint, project

    W, H = cam.width, cam.height
    x, y, _, _ = project(cam, np.asarray(centre)[None])
    _, r_px, _ = footprint(cam, np.asarray(centre)[None], np.array([radius]))
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    return (cols - x) ** 2 + ((H - rows) - y) ** 2 <= r_px[0] ** 2      # image rows grow downwards


def fit_f(d, k, w, f):
    """a_k, b, p, c of f = a_k + b d^-p + c w by least squares (p on a grid, the rest linear)."""
    best = None
    for p in np.arange(0.25, 6.01, 0.05):
        A = np.zeros((len(d), 5))
        A[np.arange(len(d)), k] = 1.0
        A[:, 3] = d ** -p
        A[:, 4] = w
        x, *_ = np.linalg.lstsq(A, f, rcond=None)
        r = float(np.sum((A @ x - f) ** 2))
        if best is None or r < best[0]:
            best = (r, x.copy(), float(p))
    _, x, p = best
    return [float(v) for v in x[:3]], float(x[3]), p, float(x[4])


def _existing(out: Path, n: int) -> list[dict] | None:
    """The renders a --work folder already holds (n frames), or None."""
    from sylva.io import imageio

    paths = [out / f"f.{i:04d}.exr" for i in range(1, n + 1)]
    if not all(p.exists() for p in paths):
        return None
    result = []
    for p in paths:
        ch, attrs = imageio.read_exr(p)
        result.append({"rgb": np.stack([ch["R"], ch["G"], ch["B"]], axis=-1),
                       "timings": json.loads(attrs["sylva:timings"])})
    return result


def timing(stage: Path, frames: list[int], work: Path, res) -> dict:
    """Render seconds of the volume part (grid dome) and of the impostor at each LOD step on these
    frames, every side warmed first on the same frames at 8x8 (so no figure holds a compile)."""
    spec = ",".join(str(f) for f in frames)
    sides = {"volume": ("volume", ["sky_shadows=grid"], None)}
    sides.update({f"impostor{k}": ("impostor", [], lod) for k, lod in enumerate(LODS)})
    for name, (method, extra, lod) in sides.items():
        render(stage, spec, work / "warm" / name, (8, 8), method, extra, lod)
    return {name: [r["timings"]["render_seconds"] for r in render(stage, spec, work / "timed" / name, res, method,
                                                                  extra, lod)]
            for name, (method, extra, lod) in sides.items()}


def forest_terms(model, frames):
    """Per forest frame (camera): the trees' predicted error and their owned share."""
    from sylva.method import auto
    from sylva.method.viewblend import instance_spheres
    from sylva.scene import scene_index

    fst = scene_index.open_stage(str(FOREST))
    fscene = scene_index.read_scene(fst, 1)
    _, fc, fr = instance_spheres(fscene)
    az = float(fscene.forest.get("azimuthStep") or 30.0)
    el = float(fscene.forest.get("elevationStep") or 30.0)
    w2l = np.linalg.inv(fscene.instances.to_world)
    out = {}
    for frame, cam in zip(frames, scene_index.read_cameras(fst, list(frames))):
        vis = auto.visible_spheres(cam, fc, fr)
        share = auto.owned_share(cam, fc, fr, vis)
        _, _, dd = auto.footprint(cam, fc, fr)
        w = auto.view_offset(w2l, fc, cam.position, np.tile([az, el], (len(fr), 1)))
        out[frame] = (float((share * model.tree_error(dd, 0, w)).sum()), float(share.sum()))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs=2, default=(1280, 720))
    ap.add_argument("--work", type=Path, help="keep the renders here (default: a temporary folder); renders it "
                                              "already holds are read back, not made again")
    args = ap.parse_args()

    from sylva.method import auto
    from sylva.method.viewblend import instance_spheres
    from sylva.scene import scene_index

    stage0 = scene_index.open_stage(str(SINGLE))
    scene0 = scene_index.read_scene(stage0, 1)
    _, centres, radii = instance_spheres(scene0)
    centre, radius = centres[0], float(radii[0])
    w2l0 = np.linalg.inv(scene0.instances.to_world)
    steps0 = [float(scene0.forest.get("azimuthStep") or 30.0), float(scene0.forest.get("elevationStep") or 30.0)]
    cases = FIT + HELD_OUT
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        stage = case_stage(work, cases, centre, radius, args.res)
        frames = f"1:{len(cases)}"
        print(f"{len(cases)} cases of the oak (radius {radius:.2f}) at {args.res[0]}x{args.res[1]}", flush=True)
        made = lambda name, method, extra=(), lod=None: (_existing(work / name, len(cases))  # noqa: E731
                                                         or render(stage, frames, work / name, args.res, method,
                                                                   list(extra), lod))
        ref = made("ref", "volume")
        grid = made("grid", "volume", ["sky_shadows=grid"])
        imp = [made(f"imp{k}", "impostor", (), lod) for k, lod in enumerate(LODS)]
        st = scene_index.open_stage(str(stage))
        cams = scene_index.read_cameras(st, [float(n) for n in range(1, len(cases) + 1)], resolution=tuple(args.res))
        rows = []
        for n, (d, az, el) in enumerate(cases):
            cam = cams[n]
            share, r_px, dd = auto.footprint(cam, centre[None], np.array([radius]))
            disc = disc_mask(cam, centre, radius)
            w = auto.view_offset(w2l0, centre[None], cam.position, [steps0])[0]
            row = {"distance": d, "azimuth": az, "elevation": el, "held_out": n >= len(FIT), "share": float(share[0]),
                   "disc_pixels": int(disc.sum()), "d": float(dd[0]), "offset": float(w)}
            e = flip_map(grid[n]["rgb"], ref[n]["rgb"])
            row["volume_f"] = float(e[disc].mean())
            for k in range(len(LODS)):
                e = flip_map(imp[k][n]["rgb"], ref[n]["rgb"])
                row[f"f{k}"] = float(e[disc].mean()) if disc.any() else 0.0
                row[f"outside{k}"] = float(e[~disc].mean()) if (~disc).any() else 0.0
                row[f"frame_flip{k}"] = float(e.mean())
            rows.append(row)
            print(f"case d={d:5.2f} az={az:4.1f} el={el:4.1f} share={row['share']:.3f} offset={w:.2f} "
                  f"f0={row['f0']:.4f} f1={row['f1']:.4f} f2={row['f2']:.4f} volume={row['volume_f']:.4f}", flush=True)
        # the costs: the near fit cases (the volume part's time grows with the pixels it covers)
        near = [n + 1 for n, r in enumerate(rows) if not r["held_out"] and r["share"] > 0.3]
        kept = work / "timings.json"
        t = json.loads(kept.read_text()) if args.work and kept.exists() else timing(stage, near, work, args.res)
        kept.write_text(json.dumps(t))
    fit = [r for r in rows if not r["held_out"]]
    d = np.array([r["d"] for r in fit for _ in LODS])
    k = np.array([kk for _ in fit for kk in range(len(LODS))])
    w = np.array([r["offset"] for r in fit for _ in LODS])
    f = np.array([r[f"f{kk}"] for r in fit for kk in range(len(LODS))])
    a, b, p, c = fit_f(d, k, w, f)
    v = float(np.mean([r["volume_f"] for r in fit]))
    volume_cost = float(sum(t["volume"]) / max(sum(t["impostor0"]), 1e-9))
    impostor_cost = [float(sum(t[f"impostor{kk}"]) / max(sum(t["impostor0"]), 1e-9)) for kk in range(len(LODS))]
    # g from the forest benchmark's blend frames (measured against the reference), the fit frames
    forest = json.loads((ROOT / "benchmarks" / "results" / "forest.json").read_text())
    measured = {float(x["frame"]): x["flip"] for run in ("spread", "shot")
                for x in forest["measured"][run]["blend-1"]["rows"]}
    # g: the error rate of the pixels outside the tree's disc in the single-tree cases (the ground
    # under its card's shadow and its sky map, the sky)
    g = float(np.mean([r["outside0"] for r in fit if r["disc_pixels"] < 0.99 * args.res[0] * args.res[1]
                       and r["share"] < 0.75]))
    # crowd: a tree's pixels in a forest err more than a lone tree's (other trees' card shadows on
    # it, trees behind it through its gaps): the trees' share of the fit frames' measured error over
    # what the lone-tree f predicts, by least squares
    model0 = auto.ErrorModel(tuple(a), b, p, g, volume_cost, v, tuple(impostor_cost), c)
    trees = forest_terms(model0, sorted(measured))
    rest = np.array([measured[fr_] - g * (1.0 - trees[fr_][1]) for fr_ in FIT_FRAMES])
    tree_part = np.array([trees[fr_][0] for fr_ in FIT_FRAMES])
    crowd = float(max(rest @ tree_part / max(tree_part @ tree_part, 1e-12), 1.0))
    frames_out = []
    for frame in sorted(measured):
        tsum, cov = trees[frame]
        pred = g * (1.0 - cov) + crowd * tsum
        frames_out.append({"frame": frame, "held_out": frame not in FIT_FRAMES, "measured": measured[frame],
                           "predicted": pred, "trees_share": cov, "trees_error": tsum})
    held = [r for r in rows if r["held_out"]]
    pred_case = lambda r, kk: float(model0.tree_error(r["d"], kk, r["offset"]))  # noqa: E731  (a lone tree)
    case_err = [abs(pred_case(r, kk) - r[f"f{kk}"]) for r in held for kk in range(len(LODS))]
    case_rel = [abs(pred_case(r, kk) - r[f"f{kk}"]) / max(r[f"f{kk}"], 1e-6) for r in held for kk in range(len(LODS))]
    for r in rows:
        r["predicted"] = [pred_case(r, kk) for kk in range(len(LODS))]
    fheld = [x for x in frames_out if x["held_out"]]
    frame_err = [abs(x["predicted"] - x["measured"]) for x in fheld]
    frame_rel = [abs(x["predicted"] - x["measured"]) / x["measured"] for x in fheld]
    report = {"fit_cases": len(fit), "held_out_cases": len(held),
              "held_out_case_abs_error_mean": float(np.mean(case_err)),
              "held_out_case_abs_error_max": float(np.max(case_err)),
              "held_out_case_rel_error_mean": float(np.mean(case_rel)),
              "fit_frames": list(FIT_FRAMES), "held_out_frames": [x["frame"] for x in fheld],
              "held_out_frame_abs_error_mean": float(np.mean(frame_err)),
              "held_out_frame_abs_error_max": float(np.max(frame_err)),
              "held_out_frame_rel_error_mean": float(np.mean(frame_rel)),
              "held_out_frame_rel_error_max": float(np.max(frame_rel)),
              "timed_frames": near, "timings": t,
              "resolution": list(args.res), "tree": "oak (sample_stages/single_tree.usda)",
              "forest": "benchmarks/results/forest.json (blend, LOD 1)"}
    fitted = {"a": a, "b": b, "p": p, "c": c, "g": g, "crowd": crowd, "volume_cost": volume_cost, "v": v,
              "impostor_cost": impostor_cost}
    MODEL.write_text(json.dumps({**fitted, "fitted": report}, indent=1) + "\n")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"model": fitted, "report": report, "cases": rows, "frames": frames_out},
                                  indent=1) + "\n")
    print(f"f(d, k, w) = {[round(x, 4) for x in a]} + {b:.4f} d^-{p:.2f} + {c:.4f} w; v {v:.4f}; g {g:.4f}; "
          f"crowd {crowd:.3f}; "
          f"volume cost {volume_cost:.1f}, impostor cost by k {[round(x, 3) for x in impostor_cost]}")
    for x in frames_out:
        print(f"frame {x['frame']:5g} {'held out' if x['held_out'] else 'fitted  '} measured {x['measured']:.4f} "
              f"predicted {x['predicted']:.4f} (trees' share {x['trees_share']:.2f})")
    print(f"held out: cases |f - measured| mean {report['held_out_case_abs_error_mean']:.4f} max "
          f"{report['held_out_case_abs_error_max']:.4f}; frames mean {report['held_out_frame_abs_error_mean']:.4f} "
          f"max {report['held_out_frame_abs_error_max']:.4f} (relative mean "
          f"{report['held_out_frame_rel_error_mean']:.2f}, max {report['held_out_frame_rel_error_max']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
