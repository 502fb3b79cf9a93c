"""Bake cost of the sample forest: what its camera path demands, and a full sphere.

    .venv/bin/python benchmarks/bake.py

For each tree: bake seconds, seconds per tile, tiles, tile size and atlas bytes,
for the demand of frames 1-120 and for every direction of the 30 x 30 degree
grid at the same tile size, measured in one run. Beside them, the paper's
Table 2 (computed sizes, 64^3 volume, AZ = EL = 30). Writes
benchmarks/results/bake.json; the last line states the totals and their ratio.
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"
PAPER_TABLE2_KB = {"proposed_prepass": {"Ds": 380, "2Ds": 335, "4Ds": 324},
                   "proposed_rendering": {"Ds": 60, "2Ds": 15, "4Ds": 4},
                   "volume_rendering": {"Ds": 2048, "2Ds": 2048, "4Ds": 2048}}


def bake_all(context, demands, plugin):
    rows = {}
    for d in demands:
        t0 = time.perf_counter()
        r = plugin.run(context, d)
        seconds = time.perf_counter() - t0
        sizes = sum(p.stat().st_size for p in (r.paths.atlas, r.paths.shadow, r.paths.sky))
        rows[d.asset] = {"seconds": seconds, "tiles": r.tiles, "seconds_per_tile": seconds / max(r.tiles, 1),
                         "resolution": r.resolution, "atlas_bytes": r.atlas_bytes, "all_files_bytes": sizes,
                         "raw_bytes": r.tiles * r.resolution ** 2 * 5 * 4}
    return rows


def main() -> int:
    import sylva  # noqa: F401
    from sylva import registry
    from sylva.jobs import bake
    from sylva.scene import scene_index

    plugin = registry.load("bake", "stage")
    stage = scene_index.open_stage(STAGE)
    scene, grid, demands = bake.analyse(stage, bake.frames_of(stage, None))
    with tempfile.TemporaryDirectory() as tmp:
        warm = plugin.BakeContext(scene=scene, grid=grid, bake_dir=Path(tmp) / "warm", max_resolution=16)
        plugin.run(warm, demands[0])                      # JIT warm-up, not measured
        ctx = plugin.BakeContext(scene=scene, grid=grid, bake_dir=Path(tmp) / "demand")
        demand_rows = bake_all(ctx, demands, plugin)
        full = []
        for d in demands:
            f = type(d)(**{**d.__dict__, "nodes": {(i, j) for i in range(grid.n_az) for j in range(grid.n_el)}})
            full.append(f)
        ctx_full = plugin.BakeContext(scene=scene, grid=grid, bake_dir=Path(tmp) / "sphere")
        sphere_rows = bake_all(ctx_full, full, plugin)
    tot = lambda rows, k: sum(r[k] for r in rows.values())  # noqa: E731
    result = {"grid_degrees": [grid.az_step, grid.el_step], "directions_in_sphere": grid.n_az * grid.n_el,
              "demand": demand_rows, "sphere": sphere_rows,
              "demand_total": {k: tot(demand_rows, k) for k in ("seconds", "tiles", "atlas_bytes")},
              "sphere_total": {k: tot(sphere_rows, k) for k in ("seconds", "tiles", "atlas_bytes")},
              "paper_table2_kb": PAPER_TABLE2_KB}
    out = ROOT / "benchmarks" / "results" / "bake.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'tree':8} {'tiles':>5} {'res':>4} {'s':>6} {'s/tile':>7} {'atlas MB':>8} | sphere {'tiles':>5} "
          f"{'s':>6} {'atlas MB':>8}")
    for name, r in demand_rows.items():
        s = sphere_rows[name]
        print(f"{name:8} {r['tiles']:5d} {r['resolution']:4d} {r['seconds']:6.2f} {r['seconds_per_tile']:7.3f} "
              f"{r['atlas_bytes'] / 1e6:8.2f} | {'':6} {s['tiles']:5d} {s['seconds']:6.2f} {s['atlas_bytes'] / 1e6:8.2f}")
    d, s = result["demand_total"], result["sphere_total"]
    print(f"paper Table 2 (KB, computed, 1 byte a channel): pre-pass {PAPER_TABLE2_KB['proposed_prepass']}, "
          f"volume {PAPER_TABLE2_KB['volume_rendering']['Ds']}")
    print(f"bake: demand {d['tiles']} tiles in {d['seconds']:.1f} s, {d['atlas_bytes'] / 1e6:.1f} MB; full sphere "
          f"{s['tiles']} tiles in {s['seconds']:.1f} s, {s['atlas_bytes'] / 1e6:.1f} MB "
          f"(demand/sphere: time {d['seconds'] / s['seconds']:.2f}, bytes {d['atlas_bytes'] / s['atlas_bytes']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
