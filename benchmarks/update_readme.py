"""Write the benchmark figures of benchmarks/results/*.json into README.md.

    .venv/bin/python benchmarks/update_readme.py      (make bench runs it last)

Replaces the text between the `figures:start` and `figures:end` markers.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- figures:start -->", "<!-- figures:end -->"


def figures() -> str:
    load = lambda name: json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())  # noqa: E731
    f, b, e, r = load("forest"), load("bake"), load("emit"), load("reference")
    nf = len(f["frames"])
    mean = lambda k: sum(x[k] for x in f["frames"]) / nf  # noqa: E731
    sweep = ", ".join(f"{k}: {v['speedup']:.2f}x at FLIP {v['mean_flip']:.3f}" for k, v in f["lod_sweep"].items())
    frames = ", ".join(f"{x['frame']:g}" for x in f["frames"])
    grids = "; ".join(f"{k} deg: bake {v['bake_seconds']:.0f} s, FLIP {v['mean_flip']:.3f}, {v['speedup']:.2f}x, "
                      f"RSS {v['peak_rss_mb']:.0f} MB" for k, v in f.get("grid_sweep", {}).items()) or "not run"
    return f"""
| `benchmarks/forest.py`: sample forest, 1280x720, frames {frames} | value |
|---|---|
| speedup, reference over impostor (emit + render), LOD target 1 texel/pixel | {f["speedup"]:.2f}x (target 30x) |
| mean FLIP / PSNR / SSIM of impostor against reference | {f["mean_flip"]:.3f} / {f["mean_psnr"]:.1f} dB / {f["mean_ssim"]:.3f} (target FLIP <= 0.1) |
| FLIP per frame | {", ".join(f"{x['flip']:.3f}" for x in f["frames"])} |
| LOD target sweep (texels per pixel: speedup, FLIP) | {sweep} |
| bake grid sweep at LOD target 1 (the forest's own grid: 30 deg, bake {f["bake_seconds"]:.0f} s) | {grids} |
| contrast ratio, impostor over reference (the paper's "lower contrast") | {f["mean_contrast_ratio"]:.3f} |
| impostor per frame: emit + render (mean) | {mean("emit_seconds"):.2f} s + {mean("render_seconds"):.2f} s |
| reference per frame (mean, camera rays) | {mean("reference_seconds"):.2f} s |
| once per forest: bake / reference light | {f["bake_seconds"]:.1f} s / {f["reference_light_seconds"]:.1f} s |
| peak RSS impostor / reference | {f["peak_rss_mb"]["impostor"]:.0f} MB / {f["peak_rss_mb"]["volume"]:.0f} MB |

| `benchmarks/bake.py`: the 8 trees, 30 x 30 degree grid | value |
|---|---|
| demand of frames 1-120 | {b["demand_total"]["tiles"]} tiles in {b["demand_total"]["seconds"]:.1f} s, {b["demand_total"]["atlas_bytes"] / 1e6:.1f} MB of atlases |
| full sphere, same tile size | {b["sphere_total"]["tiles"]} tiles in {b["sphere_total"]["seconds"]:.1f} s, {b["sphere_total"]["atlas_bytes"] / 1e6:.1f} MB |
| per tile (224x224, EXR of half-float colour and float depth, shadow tiles included) | {b["demand_total"]["seconds"] / b["demand_total"]["tiles"] * 1000:.0f} ms |
| paper Table 2 (computed, 1 byte a channel, 64^3, four directions in memory) | pre-pass 380 / 335 / 324 KB at Ds / 2Ds / 4Ds; volume 2048 KB |

| `benchmarks/emit.py`: frames 1-120, every 7th | value |
|---|---|
| emit per frame (mean) | {e["mean_seconds"]:.2f} s |
| view textures per frame | {e["mean_atlas_bytes"] / 1e6:.2f} MB (half-float EXR) |
| share rate (1 - textures / billboards) | {e["mean_share_rate"]:.2f} |
| seconds per million texels synthesised | {e["mean_seconds_per_megatexel"]:.2f} |
| consecutive frames 41-47: reusing earlier frames' textures / not | {e["consecutive"]["seconds_reuse"]:.2f} s / {e["consecutive"]["seconds_no_reuse"]:.2f} s a frame ({e["consecutive"]["reuse_rate"]:.0%} of textures reused) |

| `benchmarks/reference.py` | value |
|---|---|
| trilinear density samples per second (camera + light, 2 threads) | {r["samples_per_second"] / 1e6:.1f} M (target 180 M): camera rays {r["camera_samples_per_second"] / 1e6:.1f} M, shadow rays {r["light_samples_per_second"] / 1e6:.1f} M |
| the machine's random 4-byte fetches per second, same run | {r["random_fetch_per_second"] / 1e6:.1f} M (ratio {r["memory_floor_ratio"]:.2f}) |
| 64^3 tree, 512x512, light included | {r["tree_frame_seconds"]:.2f} s |
| sample forest frame 1, 1280x720 (light {r["forest_light_seconds"]:.1f} s + camera rays {r["forest_render_seconds"]:.1f} s) | {r["forest_frame_seconds"]:.2f} s |
| peak RSS | {r["peak_rss_mb"]:.0f} MB |
"""


def main() -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if START not in text or END not in text:
        print(f"README.md has no {START} ... {END} markers", file=sys.stderr)
        return 1
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(head + START + figures() + END + tail)
    print("README.md: benchmark figures updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
