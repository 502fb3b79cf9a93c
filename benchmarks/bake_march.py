"""The bake's dome share in the colour's own march, against a second march.

    .venv/bin/python benchmarks/bake_march.py [--every 8] [--repeats 3]

Every baked view stores the tree's colour and its dome share (the `sky`
channels, which the blend mode dims by the other trees' cover of the sky).
Until 2026-12-24 the bake rendered each view twice: once lit by the sun and
the dome, once by the dome alone (the sun's irradiance 0). Now one march sums
both (`render_orthographic(dome_share=True)`). This renders the views of the
frontier's 7.5-degree bake of the sample forest (the demand of frames 1:120 at
1280x720, every `--every`-th view of each tree) both ways in one process, view
by view, the two ways in turn (each view in the other order from the last),
after a warm-up view each way, and checks that both give the same pixels.
Writes benchmarks/results/bake_march.json.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import frontier  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FOREST = {"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}     # the frontier's "blend 7.5 deg" bakes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=int, default=8, help="every n-th view of each tree (default 8)")
    ap.add_argument("--repeats", type=int, default=3, help="rounds over the views (default 3)")
    ap.add_argument("--whole", action="store_true",
                    help="also time the whole 7.5-degree bake, `sylva bake` as the frontier runs it (2 min here)")
    args = ap.parse_args()
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.jobs import bake as bake_mod
    from sylva.render import volume
    from sylva.scene import records, scene_index

    plugin = registry.load("bake", "stage")
    whole = None
    with tempfile.TemporaryDirectory() as tmp:
        stage_file = frontier.overlay(Path(tmp), frontier.STAGES["forest"], FOREST)
        stage = scene_index.open_stage(stage_file)
        scene, grid, demands = bake_mod.analyse(stage, bake_mod.frames_of(stage, "1:120"))
        if args.whole:     # as frontier.py bakes a point: a process of its own, its whole wall time
            whole = frontier.run(["bake", stage_file, "--bake-dir", Path(tmp) / "bake"], "sylva bake, 7.5 degrees")
    context = plugin.BakeContext(scene=scene, grid=grid, bake_dir=Path("/nonexistent"))
    jobs = []            # (tree, scene lit by sun and dome, the dome alone, its light, views, window, res, distance)
    for d in demands:
        g = scene.prototypes[d.prototype]
        _, _, _, res, sun_local = plugin.bake_inputs(context, d)
        iso = plugin.isolated_scene(scene, d.prototype, sun_local)
        forest = volume.prepare(iso, context.settings, only=np.ones(1, np.bool_))
        dome_only = dataclasses.replace(iso, sun=records.Sun(iso.sun.direction, np.zeros(3), iso.sun.paths))
        centre, radius = g.bounding_sphere
        distance = radius + 2.0 * max(g.spacing)
        nodes = sorted(d.nodes, key=lambda ij: (ij[1], ij[0]))[::args.every]
        views = [to_world for to_world, _ in plugin._view_slots(context, nodes, 1, res, centre, distance)]
        jobs.append((d.asset, iso, dome_only, forest, views, 2.0 * radius, res, distance))
    s = context.settings

    def one(iso, forest, to_world, window, res, distance):
        t = time.perf_counter()
        tile = volume.render_orthographic(iso, forest, to_world, window, res, s, depth_origin=distance,
                                          dome_share=True)
        return time.perf_counter() - t, tile

    def two(iso, dome_only, forest, to_world, window, res, distance):
        t = time.perf_counter()
        tile = volume.render_orthographic(iso, forest, to_world, window, res, s, depth_origin=distance)
        tile["dome"] = volume.render_orthographic(dome_only, forest, to_world, window, res, s,
                                                  depth_origin=distance)["color"]
        return time.perf_counter() - t, tile

    asset, iso, dome_only, forest, views, window, res, distance = jobs[0]
    one(iso, forest, views[0], window, res, distance)                 # compiles, not measured
    two(iso, dome_only, forest, views[0], window, res, distance)
    seconds = {"one march": [0.0] * args.repeats, "two marches": [0.0] * args.repeats}
    worst = {"color": 0.0, "alpha": 0.0, "depth": 0.0, "dome": 0.0}
    n_views = sum(len(j[4]) for j in jobs)
    k = 0
    for r in range(args.repeats):
        for _asset, iso, dome_only, forest, views, window, res, distance in jobs:
            for to_world in views:
                first_one = k % 2 == 0
                k += 1
                for way in (("one", "two") if first_one else ("two", "one")):
                    if way == "one":
                        dt, a = one(iso, forest, to_world, window, res, distance)
                        seconds["one march"][r] += dt
                    else:
                        dt, b = two(iso, dome_only, forest, to_world, window, res, distance)
                        seconds["two marches"][r] += dt
                if r == 0:
                    for key in worst:
                        worst[key] = max(worst[key], float(np.max(np.abs(a[key] - b[key]))))
        print(f"bake_march: round {r + 1}: one march {seconds['one march'][r]:.1f} s, two marches "
              f"{seconds['two marches'][r]:.1f} s ({n_views} views)", file=sys.stderr)
    ratios = [b / a for a, b in zip(seconds["one march"], seconds["two marches"])]
    views_all = sum(len(d.nodes) for d in demands)
    # the second march's time over every view of the bake: the sampled views' difference, scaled
    saved = statistics.median(b - a for a, b in zip(seconds["one march"], seconds["two marches"])) * views_all / n_views
    result = {"stage": "sample_stages/forest.usda", "forest": FOREST, "bake_frames": "1:120",
              "views": n_views, "every": args.every, "repeats": args.repeats,
              "trees": {j[0]: {"views": len(j[4]), "resolution": j[6]} for j in jobs},
              "seconds": seconds, "speedup_per_round": ratios, "speedup_median": statistics.median(ratios),
              "max_abs_difference": worst, "whole_bake_seconds": whole, "views_all": views_all,
              "second_march_seconds_over_all_views": saved,
              "commit": frontier._commit(), "date": time.strftime("%Y-%m-%d %H:%M")}
    out = ROOT / "benchmarks" / "results" / "bake_march.json"
    tmp_out = out.with_suffix(".part")
    tmp_out.write_text(json.dumps(result, indent=1) + "\n")
    tmp_out.replace(out)
    print(f"bake_march: {n_views} views, the views' rendering {statistics.median(ratios):.2f}x quicker in one march "
          f"(rounds: {', '.join(f'{x:.2f}x' for x in ratios)}); largest pixel difference between the two ways: "
          + ", ".join(f"{k} {v:.3g}" for k, v in worst.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
