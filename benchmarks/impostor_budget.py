"""The impostor's error budget: its FLIP against the converged reference, split by source.

    .venv/bin/python benchmarks/impostor_budget.py [--stage forest] [--frames 1,40,41,80,81,120]

Each row changes one thing of the blend impostor at its defaults and renders
the frontier's error frames of the stage (benchmarks/frontier.py: the same
overlay, resolution and cached converged reference) as `sylva render`
processes, each over a bake of its own for those frames:

- views: the bake's direction grid at 15 and 7.5 degrees instead of 30 (the
  views the blend starts from are nearer the ray's direction);
- texels: LOD target 2 and tiles up to 512^2 (finer tiles, where the bake's
  demand asks for them);
- blending: the cell's four views with bilinear weights instead of three,
  the one nearest view, no parallax correction, two corrections;
- near trees: the trees within 2 bounding radii of the eye volume-rendered
  (`-s near_radii=2`), the error of close trees' impostors;
- light: the volume renderer with the bake's own light and step (the bake
  plugin's SETTINGS: the sun and the dome from the per-voxel grid, step 1): no
  impostor lit by the bake can be nearer the reference than that, since
  the bake's views are that renderer's images.

Each row's FLIP is given against the reference and against the bake-light
volume render: the second is the impostor's own error (views, texels,
blending, shadow cards) with the light made equal. Writes
benchmarks/results/impostor_budget.json; update_readme.py puts its table in
the README and docs/method.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import frontier  # noqa: E402
from sylva import registry  # noqa: E402

# the settings the bake renders its views with
BAKE_LIGHT = dict(registry.load("bake", "stage").SETTINGS)

RESULTS = frontier.RESULTS / "impostor_budget.json"


@dataclass(frozen=True)
class Row:
    name: str
    source: str
    family: str = "impostor"
    settings: dict = field(default_factory=dict)
    forest: dict = field(default_factory=dict)
    bake_args: tuple = ()

    @property
    def bake_key(self):
        return None if self.family == "volume" else json.dumps([sorted(self.forest.items()), list(self.bake_args)])


ROWS = [
    Row("blend defaults", "the impostor as it ships", forest={"lodTarget": 1.0}),
    Row("views 15 deg", "views", forest={"lodTarget": 1.0, "azimuthStep": 15.0, "elevationStep": 15.0}),
    Row("views 7.5 deg", "views", forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
    Row("texels: lod 2, tiles to 512", "texels", forest={"lodTarget": 2.0}, bake_args=("--max-resolution", "512")),
    Row("blending: 4 views bilinear", "blending", settings={"weights": "bilinear"}, forest={"lodTarget": 1.0}),
    Row("blending: no parallax correction", "blending", settings={"iterations": 0}, forest={"lodTarget": 1.0}),
    Row("blending: 2 corrections", "blending", settings={"iterations": 2}, forest={"lodTarget": 1.0}),
    Row("blending: the nearest view", "blending", settings={"weights": "nearest"}, forest={"lodTarget": 1.0}),
    Row("near trees as volume (2 radii)", "near trees", settings={"near_radii": 2.0}, forest={"lodTarget": 1.0}),
    Row("volume with the bake's light", "light", family="volume", settings=BAKE_LIGHT),
    # the sources together (the 7.5 degree row's bake): how near 0.035 the measured levers reach
    Row("views 7.5 deg, near trees, bilinear", "combined", settings={"near_radii": 2.0, "weights": "bilinear"},
        forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
    Row("views 7.5 deg, near trees, the nearest view", "combined", settings={"near_radii": 1.5, "weights": "nearest"},
        forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default="forest", choices=sorted(frontier.STAGES))
    ap.add_argument("--frames", help="override the stage's error frames, e.g. 1,41")
    ap.add_argument("--rows", help="row names separated by ';' (default: all)")
    args = ap.parse_args()
    stage = full = frontier.STAGES[args.stage]
    if args.frames:
        stage = replace(stage, error_frames=tuple(float(f) for f in args.frames.split(",")))
        if not set(stage.error_frames) <= set(full.error_frames):
            raise SystemExit(f"--frames: the reference is cached for {frontier.frames_arg(full.error_frames)} only")
    rows = ROWS if not args.rows else [r for r in ROWS if r.name in {n.strip() for n in args.rows.split(";")}]
    frames = stage.error_frames
    from sylva.tools import metrics

    out_rows = []
    with tempfile.TemporaryDirectory(prefix="impostor-budget-") as tmp_name:
        tmp = Path(tmp_name)
        frontier.run(["render", frontier.overlay(tmp, stage, {}), "--frames", frontier.frames_arg(frames[:1]),
                      "--res", 32, 18, "--method", "volume", *[a for k, v in BAKE_LIGHT.items() for a in ("-s", f"{k}={json.dumps(v)}")],
                      "-o", tmp / "warm" / "f.####.exr", "-q"], "warm-up")
        refs = frontier.reference(tmp, full, full.error_frames, 0)
        ref_img = {f: frontier.rgb(Path(refs["files"][f"{f:g}"])) for f in frames}
        bakes, light = {}, None
        # the bake-light volume first: every impostor row is also measured against it
        for row in sorted(rows, key=lambda r: r.family != "volume"):
            stage_file = frontier.overlay(tmp, stage, row.forest)
            bake_dir, bake_seconds = None, 0.0
            if row.bake_key is not None:
                if row.bake_key not in bakes:
                    bake_dir = tmp / f"bake{len(bakes)}"
                    frontier.say(f"budget: bake for {row.name}")
                    seconds = frontier.run(["bake", stage_file, "--bake-dir", bake_dir, "--frames",
                                            frontier.frames_arg(frames), *row.bake_args], f"{row.name}: sylva bake")
                    size = sum(f.stat().st_size for f in bake_dir.rglob("*") if f.is_file())
                    bakes[row.bake_key] = (bake_dir, seconds, size)
                bake_dir, bake_seconds, bake_bytes = bakes[row.bake_key]
            frontier.say(f"budget: {row.name}")
            point = frontier.Point(row.name, row.family, row.settings)
            r = frontier.render(stage_file, point, frames, tmp / "r" / str(len(out_rows)), bake_dir)
            per_frame, images = [], {}
            for f, path in zip(frames, r["files"]):
                img = frontier.rgb(path)
                images[f] = img
                entry = {"frame": f, "flip": metrics.compare(img, ref_img[f])["flip"],
                         "timings": frontier.header_timings(path)}
                if light is not None:
                    entry["flip_vs_bake_light"] = metrics.compare(img, light[f])["flip"]
                per_frame.append(entry)
            if row.family == "volume":
                light = images
            res = {"name": row.name, "source": row.source, "family": row.family, "settings": row.settings,
                   "forest": row.forest, "bake_args": list(row.bake_args), "frames": per_frame,
                   "mean_flip": float(np.mean([e["flip"] for e in per_frame])),
                   "process_seconds": r["seconds"], "bake_seconds": bake_seconds}
            if row.bake_key is not None:
                res["bake_bytes"] = bake_bytes
            if light is not None and row.family != "volume":
                res["mean_flip_vs_bake_light"] = float(np.mean([e["flip_vs_bake_light"] for e in per_frame]))
            out_rows.append(res)
            frontier.say(f"budget: {row.name}: FLIP {res['mean_flip']:.4f}"
                         + (f", against the bake's light {res['mean_flip_vs_bake_light']:.4f}"
                            if "mean_flip_vs_bake_light" in res else ""))
    result = {"stage": stage.path, "resolution": f"{stage.resolution[0]}x{stage.resolution[1]}",
              "frames": list(frames), "rows": out_rows, "measured": time.strftime("%Y-%m-%d %H:%M"),
              "commit": frontier._commit()}
    out = RESULTS if not (args.frames or args.rows) else RESULTS.with_name("impostor_budget_trial.json")
    part = out.with_suffix(".part")
    part.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(part, out)
    width = max(len(r["name"]) for r in out_rows)
    print(f"{'row':{width}}  FLIP   vs bake light  per frame")
    for r in out_rows:
        vs = r.get("mean_flip_vs_bake_light")
        print(f"{r['name']:{width}}  {r['mean_flip']:.4f} {'' if vs is None else f'{vs:.4f}':>13}  "
              + " ".join(f"{e['flip']:.3f}" for e in r["frames"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
