"""Reference renderer benchmark: trilinear samples per second on this machine,
a 64^3 tree at 512x512 and frame 1 of the sample forest at 1280x720, beside
the machine's own random-fetch rate measured in the same run; and the same
forest frame with the dome read from the per-voxel grid (`sky_shadows` grid,
the fast preview) on the same light: its camera seconds and how far its
image is from the default's.

    .venv/bin/python benchmarks/reference.py      (or: make bench)

Writes benchmarks/results/reference.json; the last line states the figure.
"""
from __future__ import annotations

import json
import platform
import resource
import sys
import time
from pathlib import Path

import numba
import numpy as np

import sylva  # noqa: F401
from sylva import registry
from sylva.scene import scene_index

ROOT = Path(__file__).resolve().parents[1]
TARGET = 180e6


@numba.njit(parallel=True, cache=True)
def _random_fetch(data, n_per_thread, threads):
    total = 0.0
    for t in numba.prange(threads):
        x = np.uint64(12345 + 7919 * t)
        acc = 0.0
        mask = np.uint64(data.size - 1)
        for _ in range(n_per_thread):
            x = x * np.uint64(6364136223846793005) + np.uint64(1442695040888963407)
            acc += data[(x >> np.uint64(20)) & mask]
        total += acc
    return total


def random_fetch_rate() -> float:
    """Dependent-free random 4-byte reads per second from a 256 MiB array, all cores."""
    data = np.ones(1 << 26, np.float32)
    threads = numba.get_num_threads()
    _random_fetch(data, 1000, threads)
    n = 20_000_000
    t0 = time.perf_counter()
    _random_fetch(data, n, threads)
    return n * threads / (time.perf_counter() - t0)


def render(stage_file, frame, res=None, settings=None, cache=None):
    volume = registry.load("volume", "delegate")
    stage = scene_index.open_stage(ROOT / stage_file)
    scene = scene_index.read_scene(stage, frame, resolution=res)
    t0 = time.perf_counter()
    out = volume.render(scene, settings or {}, cache=cache)
    wall = time.perf_counter() - t0
    return wall, out["stats"], out["color"]


def main() -> int:
    # warm the JIT caches on a tiny frame so compile time is not measured
    render("sample_stages/single_tree.usda", 1, (16, 16))
    tree_s, tree, _ = render("sample_stages/single_tree.usda", 1, (512, 512))
    cache = {}
    forest_s, forest, color = render("sample_stages/forest.usda", 1, cache=cache)
    _, grid, grid_color = render("sample_stages/forest.usda", 1, settings={"sky_shadows": "grid"}, cache=cache)
    samples = forest["samples"] + forest["light_samples"]
    seconds = forest["render_seconds"] + forest["light_seconds"]
    sps = samples / seconds
    fetch = random_fetch_rate()
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": numba.get_num_threads(),
                    "python": sys.version.split()[0], "numba": numba.__version__},
        "samples_per_second": sps,
        "camera_samples_per_second": forest["samples"] / forest["render_seconds"],
        "light_samples_per_second": forest["light_samples"] / max(forest["light_seconds"], 1e-9),
        "tree_frame_seconds": tree_s,
        "tree_light_seconds": tree["light_seconds"],
        "forest_frame_seconds": forest_s,
        "forest_light_seconds": forest["light_seconds"],
        "forest_render_seconds": forest["render_seconds"],
        "forest_samples": samples,
        "forest_grid_render_seconds": grid["render_seconds"],
        "forest_grid_mean_abs_difference": float(np.abs(grid_color - color).mean() / color.mean()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "random_fetch_per_second": fetch,
        "memory_floor_ratio": sps / fetch,
        "target_samples_per_second": TARGET,
    }
    out = ROOT / "benchmarks" / "results" / "reference.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    for k, v in result.items():
        if k != "machine":
            print(f"{k:28s} {v:,.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    print(f"reference: {sps / 1e6:.1f} M trilinear samples/s on {numba.get_num_threads()} threads "
          f"({sps / TARGET:.2f}x the 180 M target, {sps / fetch:.2f}x the random-fetch rate); "
          f"forest frame {forest_s:.2f} s, tree frame {tree_s:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
