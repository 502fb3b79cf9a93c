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
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sylva import registry
from sylva.errors import InputError
from sylva.io import files, framespec, imageio
from sylva.jobs import bake as bake_mod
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
               label="the reference", marker="s", color="k")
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


@dataclass(frozen=True)
class Run:
    """One row set of the chart: a delegate with settings over the job's.
    key: its name in compare.json; title: its label in the chart and summary."""
    key: str
    method: str
    settings: dict
    title: str


def _rgb(aovs) -> np.ndarray:
    return np.asarray(aovs["color"], np.float32)


def _session(stage_path, stage, frames, method: str, given: dict, out_dir: Path, camera, resolution, settings):
    """A render session of `method` over the frames, as `sylva render` opens one: its
    settings resolved over the forest's authored values, then `given` (checked)."""
    from sylva import delegate as contract

    d = registry.delegate(method)
    values = d.settings.resolve(forest=scene_index.forest_settings(stage), values=given)
    job = contract.Job(method=method, stage_path=str(stage_path), stage=stage, frames=list(frames), settings=values,
                       out_dir=out_dir, camera=camera, resolution=resolution, render_settings=settings,
                       bake_dir=out_dir / "bake", emit_dir=out_dir / "emit", quiet=True, say=lambda m: None)
    return d.open(job)


def compare(stage_path, frames_spec=None, *, runs, reference: str, out_dir=None, camera=None,
            resolution=None, settings=None, out=print) -> dict:
    """runs: the Run of each setting charted; reference: the delegate every frame is measured against."""
    checks.folder(out_dir, "-o")
    checks.resolution(resolution)
    out_dir = Path(out_dir) if out_dir else Path(stage_path).resolve().parent / "compare"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot write output: {exc.strerror}") from exc
    stage = scene_index.open_stage(stage_path)
    frames = bake_mod.frames_of(stage, frames_spec)
    for run in runs:         # every run's settings checked before any work
        d = registry.delegate(run.method)
        d.settings.resolve(forest=scene_index.forest_settings(stage), values=run.settings)
    session = _session(stage_path, stage, frames, reference, {}, out_dir, camera, resolution, settings)
    light_seconds = 0.0      # the reference's light, each frame making what it newly sees: reported apart
    reference_rgb, ref_rows = {}, []
    try:
        for f in frames:
            t = time.perf_counter()
            aovs = session.render(f)
            made = float(aovs["stats"].get("light_seconds", 0.0))
            light_seconds += made
            ref_rows.append({"frame": f, "reference_seconds": time.perf_counter() - t - made})
            reference_rgb[f] = _rgb(aovs)
            imageio.write_exr(out_dir / framespec.expand("reference.####.exr", f), aovs, ("color", "alpha", "depth"))
            out(f"reference frame {f:g}: {ref_rows[-1]['reference_seconds']:.2f} s")
    finally:
        session.close()
    t0 = time.perf_counter()
    path_frames = bake_mod.frames_of(stage, None)
    bake_mod.bake(stage_path, ",".join(f"{x:g}" for x in sorted({*path_frames, *frames})),
                  bake_dir=out_dir / "bake", camera=camera, resolution=resolution, settings=settings,
                  out=lambda m: out(f"bake: {m}"), every_view=True)     # one bake every run's views come from
    bake_seconds = time.perf_counter() - t0
    sweeps, titles = {}, {}
    for run in runs:
        rows, titles[run.key] = [], run.title
        session = _session(stage_path, stage, frames, run.method, run.settings, out_dir, camera, resolution, settings)
        try:
            session.render(frames[0])    # not measured: kernel caches, the bakes loaded, the shadow maps built
            for f, ref in zip(frames, ref_rows):
                t = time.perf_counter()
                aovs = session.render(f)
                seconds = time.perf_counter() - t
                stats = aovs.get("stats", {})
                imageio.write_exr(out_dir / framespec.expand(f"{run.key}.####.exr", f), aovs,
                                  ("color", "alpha", "depth"))
                m = metrics.compare(_rgb(aovs), reference_rgb[f])
                rows.append({"frame": f, "synthesis_seconds": stats.get("synthesis_seconds", 0.0),
                             "render_seconds": stats.get("render_seconds", 0.0), "impostor_seconds": seconds,
                             "reference_seconds": ref["reference_seconds"],
                             "speedup": ref["reference_seconds"] / seconds, **m})
                rows[-1]["volume_trees"] = int(stats.get("volume_trees", 0))     # drawn by the reference kernel
                out(f"{run.key}, frame {f:g}: {seconds:.2f} s, FLIP {m['flip']:.3f}")
        finally:
            session.close()
        sweeps[run.key] = rows
    summary = {key: {
        "speedup": sum(r["reference_seconds"] for r in rows) / sum(r["impostor_seconds"] for r in rows),
        "mean_flip": float(np.mean([r["flip"] for r in rows])), "mean_psnr": float(np.mean([r["psnr"] for r in rows])),
        "mean_ssim": float(np.mean([r["ssim"] for r in rows])),
        "mean_contrast_ratio": float(np.mean([r["contrast_ratio"] for r in rows]))} for key, rows in sweeps.items()}
    result = {"stage": str(Path(stage_path).resolve()), "frames": frames, "reference": ref_rows,
              "reference_method": reference, "reference_light_seconds": light_seconds, "bake_seconds": bake_seconds,
              "impostor": sweeps, "summary": summary}
    files.write_text(out_dir / "compare.json", json.dumps(result, indent=2) + "\n")
    chart(ref_rows, {titles[k]: rows for k, rows in sweeps.items()},
          out_dir / "compare.png", f"Sylva: speed against accuracy, {Path(stage_path).name}")
    for key, s in summary.items():
        out(f"{titles[key]}: speedup {s['speedup']:.2f}x, mean FLIP {s['mean_flip']:.3f}, "
            f"PSNR {s['mean_psnr']:.2f}, contrast ratio {s['mean_contrast_ratio']:.3f}")
    out(f"chart: {out_dir / 'compare.png'}")
    return result
