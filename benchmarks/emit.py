"""Emit cost per frame of the sample forest (frames 1-120 every 7th), and of
consecutive frames with and without reusing earlier frames' view textures.

    .venv/bin/python benchmarks/emit.py

Per frame: seconds, seconds per texel synthesised, view-atlas bytes, visible
billboards, textures made and the share rate (1 - textures / billboards).
Then frames 40-47 one by one, twice in the same process: with the view
textures of earlier frames kept (what `sylva render --frames 1-120` does) and
with them dropped before every frame; the ratio is of the two.
Writes benchmarks/results/emit.json; the last lines state the means.
"""
from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"


def main() -> int:
    import sylva  # noqa: F401
    from sylva.jobs import bake, emit

    frames = "1:120x7"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bake.bake(STAGE, None, bake_dir=tmp / "bake", out=lambda m: None)
        cache = {}
        emit.emit(STAGE, "1", bake_dir=tmp / "bake", emit_dir=tmp / "warm", out=lambda m: None, bake_cache=cache)
        results, _ = emit.emit(STAGE, frames, bake_dir=tmp / "bake", emit_dir=tmp / "emit", out=lambda m: None,
                               bake_cache=cache)
        runs = {}
        for mode in ("no_reuse", "reuse"):
            rows_m = []
            for f in range(40, 48):
                if mode == "no_reuse" or f == 40:
                    for tree in cache.values():
                        tree.views.clear()
                (r,), _ = emit.emit(STAGE, str(f), bake_dir=tmp / "bake", emit_dir=tmp / mode, out=lambda m: None,
                                    bake_cache=cache)
                rows_m.append({"frame": f, "seconds": r.seconds, "textures": r.textures, "reused": r.reused})
            runs[mode] = rows_m
    rows = [{"frame": r.frame, "seconds": r.seconds, "texels": r.texels,
             "seconds_per_megatexel": r.seconds / max(r.texels, 1) * 1e6, "atlas_bytes": r.atlas_bytes,
             "billboards": r.visible, "textures": r.textures,
             "share_rate": 1 - r.textures / r.visible if r.visible else 0.0, "culled": r.culled,
             "camera_inside": r.inside} for r in results]
    mean = lambda k: sum(r[k] for r in rows) / len(rows)  # noqa: E731
    result = {"frames": rows, "mean_seconds": mean("seconds"), "mean_atlas_bytes": mean("atlas_bytes"),
              "mean_share_rate": mean("share_rate"), "mean_seconds_per_megatexel": mean("seconds_per_megatexel")}
    # frame 40 starts both runs from an empty cache: the consecutive ones are 41-47
    seq = {m: [r for r in rows_m if r["frame"] > 40] for m, rows_m in runs.items()}
    result["consecutive"] = {
        "frames": runs,
        "seconds_reuse": sum(r["seconds"] for r in seq["reuse"]) / len(seq["reuse"]),
        "seconds_no_reuse": sum(r["seconds"] for r in seq["no_reuse"]) / len(seq["no_reuse"]),
        "reuse_rate": sum(r["reused"] for r in seq["reuse"]) / max(1, sum(r["textures"] for r in seq["reuse"])),
    }
    c = result["consecutive"]
    c["speedup"] = c["seconds_no_reuse"] / c["seconds_reuse"]
    (ROOT / "benchmarks" / "results" / "emit.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'frame':>5} {'s':>6} {'Mtexel':>7} {'atlas MB':>8} {'bboards':>7} {'textures':>8} {'shared':>6}")
    for r in rows:
        print(f"{r['frame']:5g} {r['seconds']:6.2f} {r['texels'] / 1e6:7.3f} {r['atlas_bytes'] / 1e6:8.2f} "
              f"{r['billboards']:7d} {r['textures']:8d} {r['share_rate']:6.2f}")
    print(f"emit: {result['mean_seconds']:.2f} s a frame, {result['mean_atlas_bytes'] / 1e6:.2f} MB of view textures "
          f"a frame, share rate {result['mean_share_rate']:.2f}, "
          f"{result['mean_seconds_per_megatexel']:.2f} s per million texels")
    print(f"consecutive frames 41-47: {c['seconds_reuse']:.2f} s a frame reusing earlier frames' textures "
          f"({c['reuse_rate']:.0%} reused) against {c['seconds_no_reuse']:.2f} s without: {c['speedup']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
