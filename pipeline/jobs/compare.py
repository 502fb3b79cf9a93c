"""`sylva compare`: how much quality do we trade for speed, on this shot?

    sylva compare STAGE [--frames SPEC] [--lod-targets 1,0.5,0.25] [--error-budgets 0.075,0.035]
                        [-o DIR] [--res W H]

Renders the frames with the reference (volume), with impostors in each
mode (blend, paper) at each LOD target (texels per screen pixel) and with the
auto method at each error budget (predicted mean FLIP a frame), in this
process, each impostor setting as one in-memory render job (shot.Shot) as
`sylva render` runs it, and writes to DIR
(default compare/ beside the stage): compare.json (per frame and per setting:
seconds, FLIP, PSNR, SSIM, contrast ratio, speedup), compare.png (seconds
against FLIP) and every frame as EXR. Bake and the reference light are done
once and reported apart.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from sylva import registry
from sylva.errors import InputError
from sylva.io import files, framespec, imageio
from sylva.jobs import bake as bake_mod
from sylva.method import auto
from sylva.scene import scene_index
from sylva.tools import checks, metrics


def chart(reference_rows, sweeps: dict, path: Path, title: str) -> Path:
    """Seconds per frame against FLIP: the reference at 0, each impostor setting's
    frames and mean (sweeps: a label per setting -> its rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.scatter([r["reference_seconds"] for r in reference_rows], [0.0] * len(reference_rows),
               label="volume (reference)", marker="s", color="k")
    for name, rows in sweeps.items():
        pts = ax.scatter([r["impostor_seconds"] for r in rows], [r["flip"] for r in rows], alpha=0.35, s=14)
        ax.scatter([np.mean([r["impostor_seconds"] for r in rows])], [np.mean([r["flip"] for r in rows])],
                   color=pts.get_facecolor()[0][:3], s=70, edgecolor="k",
                   label=f"{name} (mean)")
    ax.set_xlabel("seconds per frame")
    ax.set_ylabel("FLIP against the reference")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _label(key: str) -> str:
    kind, value = key.split("-", 1)
    return f"auto, budget {value}" if kind == "auto" else f"impostor {kind}, {value} texels/pixel"


def _rgb(aovs) -> np.ndarray:
    return np.asarray(aovs["color"], np.float32)


def compare(stage_path, frames_spec=None, *, lod_targets=(1.0, 0.5, 0.25), out_dir=None, camera=None,
            resolution=None, settings=None, out=print, modes=("blend", "paper"), budgets=()) -> dict:
    if not lod_targets or any(not (math.isfinite(t) and t > 0) for t in lod_targets):
        raise InputError(f"--lod-targets {lod_targets}: give positive texels per screen pixel, e.g. 1,0.5")
    budgets = tuple(auto.check_budget(b, "--error-budgets") for b in budgets)
    model = auto.ErrorModel.load() if budgets else None
    checks.folder(out_dir, "-o")
    checks.resolution(resolution)
    out_dir = Path(out_dir) if out_dir else Path(stage_path).resolve().parent / "compare"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot write output: {exc.strerror}") from exc
    stage = scene_index.open_stage(stage_path)
    frames = bake_mod.frames_of(stage, frames_spec)
    volume = registry.load("volume", "delegate")
    light: dict = {}      # the job's light, each frame making what it newly sees
    light_seconds = 0.0
    reference = {}
    ref_rows = []
    for f in frames:
        t = time.perf_counter()
        aovs = volume.render(scene_index.read_scene(stage, f, camera=camera, resolution=resolution,
                                                    settings=settings), cache=light)
        made = aovs["stats"]["light_seconds"]
        light_seconds += made
        ref_rows.append({"frame": f, "reference_seconds": time.perf_counter() - t - made})
        reference[f] = _rgb(aovs)
        imageio.write_exr(out_dir / framespec.expand("reference.####.exr", f), aovs, ("color", "alpha", "depth"))
        out(f"reference frame {f:g}: {ref_rows[-1]['reference_seconds']:.2f} s")
    t0 = time.perf_counter()
    path_frames = bake_mod.frames_of(stage, None)
    bake_mod.bake(stage_path, ",".join(f"{x:g}" for x in sorted({*path_frames, *frames})),
                  bake_dir=out_dir / "bake", camera=camera, resolution=resolution, settings=settings,
                  out=lambda m: out(f"bake: {m}"), method="impostor")     # the impostor rows need every view
    bake_seconds = time.perf_counter() - t0
    sweeps = {}
    from sylva.jobs.shot import Shot

    def shot(mode, lod, budget=None):   # the in-memory render job, as `sylva render` runs it
        request = (lambda scene: auto.Request(budget, model)) if budget is not None else None
        return Shot(stage_path, out_dir / "bake", emit_dir=out_dir / "emit", camera=camera, resolution=resolution,
                    settings=settings, lod_target=lod, mode=mode, say=lambda m: None, auto=request)

    # warm-up, not measured: the impostor kernels' JIT caches
    for mode in modes:
        shot(mode, lod_targets[0]).render(frames[0])
    if budgets:
        shot("blend", lod_targets[0], budgets[-1]).render(frames[0])
    # (mode, LOD target, budget): each impostor mode at each LOD target, then auto at each budget
    runs = [(mode, lod, None) for mode in modes for lod in lod_targets] + [("auto", 1.0, b) for b in budgets]
    for mode, lod, budget in runs:
        rows, job = [], shot("blend" if budget is not None else mode, lod, budget)
        label = f"auto-{budget:g}" if budget is not None else f"{mode}-{lod:g}"
        job.render(frames[0])        # loads the bakes and builds the shadow maps: once per shot, not per frame
        for f, ref in zip(frames, ref_rows):
            t = time.perf_counter()
            aovs, timings = job.render(f)
            seconds = time.perf_counter() - t
            imageio.write_exr(out_dir / framespec.expand(f"{label}.####.exr", f), aovs,
                              ("color", "alpha", "depth"))
            m = metrics.compare(_rgb(aovs), reference[f])
            rows.append({"frame": f, "synthesis_seconds": timings.get("synthesis_seconds", 0.0),
                         "render_seconds": timings.get("render_seconds", 0.0), "impostor_seconds": seconds,
                         "reference_seconds": ref["reference_seconds"],
                         "speedup": ref["reference_seconds"] / seconds, **m})
            if budget is not None:
                rows[-1]["volume_trees"] = int(timings.get("volume_trees", 0))
            out(f"{label}, frame {f:g}: {seconds:.2f} s, FLIP {m['flip']:.3f}")
        sweeps[label] = rows
    summary = {key: {
        "speedup": sum(r["reference_seconds"] for r in rows) / sum(r["impostor_seconds"] for r in rows),
        "mean_flip": float(np.mean([r["flip"] for r in rows])), "mean_psnr": float(np.mean([r["psnr"] for r in rows])),
        "mean_ssim": float(np.mean([r["ssim"] for r in rows])),
        "mean_contrast_ratio": float(np.mean([r["contrast_ratio"] for r in rows]))} for key, rows in sweeps.items()}
    result = {"stage": str(Path(stage_path).resolve()), "frames": frames, "reference": ref_rows,
              "reference_light_seconds": light_seconds, "bake_seconds": bake_seconds,
              "impostor": sweeps, "summary": summary}
    files.write_text(out_dir / "compare.json", json.dumps(result, indent=2) + "\n")
    chart(ref_rows, {_label(k): rows for k, rows in sweeps.items()},
          out_dir / "compare.png", f"Sylva: speed against accuracy, {Path(stage_path).name}")
    for key, s in summary.items():
        out(f"{_label(key)}: speedup {s['speedup']:.2f}x, mean FLIP {s['mean_flip']:.3f}, "
            f"PSNR {s['mean_psnr']:.2f}, contrast ratio {s['mean_contrast_ratio']:.3f}")
    out(f"chart: {out_dir / 'compare.png'}")
    return result
