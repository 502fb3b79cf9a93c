"""The paper's tables, measured by Sylva side by side in one run.

    .venv/bin/python benchmarks/paper_tables.py [--repeats 3] [--forest-frame 1]

- Table 1: the oak of sample_stages/single_tree.usda (a 64^3 grid) at distances
  Ds, 2Ds, 4Ds chosen so that the paper mode's view texture is about 110, 54
  and 26 texels across (one texel a pixel at LOD target 1): Sylva's pre-pass
  (the paper mode's view-texture synthesis), its render and their total,
  against the reference volume rendering of the same frame (its camera pass;
  the once-per-tree light apart), beside the paper's ratios 8.5x / 4.4x / 2.0x.
  The blend mode (no pre-pass) is measured beside it. Every side is warmed on
  the same frame first and timed `--repeats` times (the median).
- Table 2: memory per representation at each distance, measured (the arrays
  Sylva holds: the four baked tiles a view texture is made from and all the
  tree's baked tiles, the view texture, the blend mode's packed tiles; the
  reference's density-and-colour grid and its light lattice) and computed at
  the paper's one byte a channel, beside the paper's KB.
- Section 6.1: the oak at Ds, elevation 15, azimuth 0, 10, 20, 30 degrees:
  FLIP and contrast ratio of both impostor modes against the reference.
- Section 6.2: the sample forest (8 trees of 64^3, 128 instances), one frame
  at 1280x720: seconds of both methods and the ratio, beside the paper's 30.5 s
  against 90.8 s.

Writes benchmarks/results/paper_tables.json; the last line states the ratios.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
SINGLE = ROOT / "sample_stages" / "single_tree.usda"
FOREST = ROOT / "sample_stages" / "forest.usda"
RES = (256, 256)
TEXELS = (110, 54, 26)
PAPER_T1 = {"prepass": (0.120, 0.064, 0.048), "render": (0.122, 0.052, 0.026), "total": (0.242, 0.116, 0.074),
            "volume": (2.056, 0.511, 0.145)}
PAPER_T2_KB = {"prepass": (380, 335, 324), "render": (60, 15, 4), "volume": (2048, 2048, 2048)}
PAPER_FOREST = {"proposed_seconds": 30.5, "volume_seconds": 90.8}


def _stage(folder: Path, name: str, cases, centre, radius) -> Path:
    from error_model import case_stage

    sub = folder / name
    sub.mkdir(parents=True, exist_ok=True)
    return case_stage(sub, cases, centre, radius, RES, aperture=24.0)


def _median_render(fn, repeats):
    out = [fn() for _ in range(repeats)]
    return {k: statistics.median(o[k] for o in out) for k in out[0] if isinstance(out[0][k], (int, float))}, out[-1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--forest-frame", type=float, default=1.0)
    args = ap.parse_args()

    import sylva  # noqa: F401
    from sylva.jobs import bake as bake_mod
    from sylva.plugins.impostor.shot import Shot
    from sylva.method.viewblend import instance_spheres
    from sylva.scene import scene_index
    from sylva.tools import metrics

    from sylva.cache import Cache
    from sylva.render import volume
    scene0 = scene_index.read_scene(scene_index.open_stage(str(SINGLE)), 1)
    _, centres, radii = instance_spheres(scene0)
    centre, radius = centres[0], float(radii[0])
    result = {"resolution": list(RES), "tree": "oak, 64^3 (sample_stages/single_tree.usda)", "repeats": args.repeats}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def shot_of(stage, mode):
            return Shot(stage, tmp / "bake", mode=mode, resolution=RES, say=lambda m: None)

        def bake(stage):
            bake_mod.bake(str(stage), None, bake_dir=tmp / "bake", out=lambda m: None, resolution=RES)

        # the distance whose view texture is 110 texels: the texture's size falls as 1 / distance
        d = 6.0
        for _ in range(3):
            stage = _stage(tmp, f"probe{d:.3f}", [(d, 0.0, 15.0)], centre, radius)
            bake(stage)
            _, t = shot_of(stage, "paper").render(1.0)
            across = math.sqrt(max(t.get("view_texels", 1), 1))
            d *= across / TEXELS[0]
        cases = [(d * 2 ** i, 0.0, 15.0) for i in range(3)]
        views = [(d, az, 15.0) for az in (0.0, 10.0, 20.0, 30.0)]
        stage = _stage(tmp, "tables", cases + views, centre, radius)
        bake(stage)
        st = scene_index.open_stage(str(stage))
        light = Cache.unbounded()
        volume.render(scene_index.read_scene(st, 1.0, resolution=(8, 8)), {}, cache=Cache.unbounded())      # warm
        volume.prepare(scene_index.read_scene(st, 1.0, resolution=RES), cache=light)        # the light, once
        shots = {m: shot_of(stage, m) for m in ("paper", "blend")}
        for m in shots.values():
            m.render(1.0)                                                                    # warm, bakes loaded
        table1, table2 = [], []
        images = {}
        for n, (dist, az, el) in enumerate(cases + views, start=1):
            scene = scene_index.read_scene(st, float(n), resolution=RES)

            def ref():
                t0 = time.perf_counter()
                aovs = volume.render(scene, {}, cache=light)
                return {"seconds": time.perf_counter() - t0, "render_seconds": aovs["stats"]["render_seconds"],
                        "aovs": aovs}
            r_t, r_last = _median_render(ref, args.repeats if n <= len(cases) else 1)
            row = {"frame": n, "distance_radii": dist, "azimuth": az, "elevation": el,
                   "volume_seconds": r_t["render_seconds"]}
            for mode, job in shots.items():
                def imp(job=job):
                    for baked in job.bake_cache.values():
                        baked.views.clear()         # the paper's pre-pass runs every frame: no texture kept
                    t0 = time.perf_counter()
                    aovs, timings = job.render(float(n))
                    return {"seconds": time.perf_counter() - t0, **timings, "aovs": aovs}
                i_t, i_last = _median_render(imp, args.repeats if n <= len(cases) else 1)
                row[f"{mode}_prepass_seconds"] = i_t.get("synthesis_seconds", 0.0)
                row[f"{mode}_render_seconds"] = i_t.get("render_seconds", 0.0) + i_t.get("prepare_seconds", 0.0)
                row[f"{mode}_total_seconds"] = row[f"{mode}_prepass_seconds"] + row[f"{mode}_render_seconds"]
                if mode == "paper":
                    row["view_texture_texels_across"] = math.sqrt(max(i_t.get("view_texels", 0), 0))
                images[(n, mode)] = i_last["aovs"]["color"]
                m = metrics.compare(i_last["aovs"]["color"], r_last["aovs"]["color"])
                row[f"{mode}_flip"], row[f"{mode}_contrast_ratio"] = m["flip"], m["contrast_ratio"]
            row["speedup_paper"] = row["volume_seconds"] / max(row["paper_total_seconds"], 1e-9)
            row["speedup_blend"] = row["volume_seconds"] / max(row["blend_total_seconds"], 1e-9)
            if n <= len(cases):
                k = n - 1
                row["paper_speedup"] = PAPER_T1["volume"][k] / PAPER_T1["total"][k]
                row["paper_seconds"] = {key: v[k] for key, v in PAPER_T1.items()}
                table1.append(row)
                # Table 2: memory, measured and computed
                job = shots["paper"]
                bakes = job.bake_cache
                baked = next(iter(bakes.values()))
                tiles = baked.tiles
                r = baked.resolution
                tile_bytes = [t.nbytes for t in tiles.values()]
                four = 4 * (tile_bytes[0] if tile_bytes else 0) + baked.shadow.nbytes
                texels = row["view_texture_texels_across"] ** 2
                forest = volume.prepare(scene, cache=light)
                pk = shots["blend"].cache.get("blend")
                table2.append({
                    "distance": ["Ds", "2Ds", "4Ds"][k],
                    "measured_kb": {"prepass_four_tiles": four / 1024,
                                    "prepass_all_tiles": (sum(tile_bytes) + baked.shadow.nbytes
                                                          + baked.sky_shadow.nbytes) / 1024,
                                    "render_view_texture": texels * 5 * 4 / 1024,
                                    "blend_packed_tiles": (pk[2].tex.nbytes / 1024) if pk else None,
                                    "volume_grid": forest.rgba.nbytes / 1024,
                                    "volume_light": forest.light.nbytes / 1024},
                    "computed_kb_one_byte_a_channel": {"prepass": (4 * r * r * 5 + r * r) / 1024,
                                                       "render": texels * 5 / 1024,
                                                       "volume": 64 ** 3 * 8 / 1024},
                    "paper_kb": {key: v[k] for key, v in PAPER_T2_KB.items()},
                    "tile_resolution": r})
            else:
                result.setdefault("section_6_1", []).append(row)
            print(f"frame {n}: d {dist:.2f} R, az {az:g}: volume {row['volume_seconds']:.3f} s, paper "
                  f"{row['paper_prepass_seconds']:.3f} + {row['paper_render_seconds']:.3f} s, blend "
                  f"{row['blend_total_seconds']:.3f} s; FLIP paper {row['paper_flip']:.3f} blend {row['blend_flip']:.3f}",
                  flush=True)
        result["table_1"], result["table_2"] = table1, table2
        # section 6.2: the forest, one frame at its own resolution
        fst = scene_index.open_stage(str(FOREST))
        bake_mod.bake(str(FOREST), None, bake_dir=tmp / "fbake", out=lambda m: None)
        fl = Cache.unbounded()
        t0 = time.perf_counter()
        volume.prepare(scene_index.read_scene(fst, args.forest_frame), cache=fl)
        f_light = time.perf_counter() - t0
        t0 = time.perf_counter()
        fref = volume.render(scene_index.read_scene(fst, args.forest_frame), {}, cache=fl)
        f_vol = time.perf_counter() - t0
        forest_row = {"frame": args.forest_frame, "volume_seconds": f_vol, "volume_light_seconds": f_light,
                      "paper": PAPER_FOREST, "paper_reported_ratio": PAPER_FOREST["volume_seconds"] / PAPER_FOREST[
                          "proposed_seconds"]}
        for mode in ("paper", "blend"):
            job = Shot(FOREST, tmp / "fbake", mode=mode, say=lambda m: None)
            job.render(args.forest_frame)           # once per shot: bakes, shadow maps
            for baked in job.bake_cache.values():
                baked.views.clear()                 # the paper's pre-pass runs every frame: no texture kept
            t0 = time.perf_counter()
            aovs, _ = job.render(args.forest_frame)
            forest_row[f"{mode}_seconds"] = time.perf_counter() - t0
            forest_row[f"{mode}_ratio"] = f_vol / forest_row[f"{mode}_seconds"]
            forest_row[f"{mode}_flip"] = metrics.flip(aovs["color"], fref["color"])
        result["section_6_2"] = forest_row
    out = ROOT / "benchmarks" / "results" / "paper_tables.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    t1 = ", ".join(f"{r['speedup_paper']:.1f}x (paper {r['paper_speedup']:.1f}x)" for r in table1)
    print(f"Table 1, volume over the paper mode's total at Ds, 2Ds, 4Ds: {t1}; forest frame: volume "
          f"{forest_row['volume_seconds']:.1f} s, paper mode {forest_row['paper_seconds']:.2f} s "
          f"({forest_row['paper_ratio']:.1f}x; the paper: 90.8 / 30.5 s = 3.0x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
