"""Reference renderer benchmark. The headline: the camera pass's samples per
second on frame 1 of the sample forest (what every frame pays, and the auto
method's volume part) beside a plain one-channel trilinear march over the same
grids and camera rays measured in the same run (the machine's ceiling for
it), the once-per-forest light pass reported apart. Also: trilinear samples per second on this machine,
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
import math
import platform
import resource
import sys
import time
from pathlib import Path

import numba
import numpy as np

import sylva  # noqa: F401
from sylva.kernels.bvh import STACK, candidates, hit_buffer, ray_box_rcp, reciprocal
from sylva.kernels.camera import camera_ray
from sylva.kernels.grid import cell_inside, gather, grid_ray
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


@numba.njit(parallel=True, cache=True)
def _plain_march(camera, dt, grids, tree, counts):
    """The machine's ceiling for the camera pass: every camera ray of the frame
    marched through the trees' boxes at step dt, one trilinear density fetch a
    step (one channel, no light, no colour, no empty-space skipping), each tree
    on its own, stopping where the reference stops (transmittance 1e-5).
    counts[row] gets the row's samples; returns the sum of the transmittances
    (so nothing is optimised away)."""
    cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, near, far, width, height = camera
    density, proto_off, proto_dims, proto_box, origin, inv_spacing, gamma = grids[:7]
    w2l = grids[11]
    inst_proto = grids[10]
    total = 0.0
    for row in numba.prange(height):
        hits = hit_buffer(tree)
        stack = np.empty(STACK, np.int32)
        n_s = 0
        acc = 0.0
        for col in range(width):
            ox, oy, oz, dx, dy, dz = camera_ray(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off,
                                                (col + 0.5) / width, (row + 0.5) / height)
            n = candidates(ox, oy, oz, dx, dy, dz, near, far, tree, hits, stack)
            tau = 0.0
            for h in range(n):
                inst = hits[h]
                p = inst_proto[inst]
                g0x, g0y, g0z, gdx, gdy, gdz, dlen = grid_ray(w2l, inst, p, origin, inv_spacing, ox, oy, oz,
                                                              dx, dy, dz)
                bx = proto_box[p]
                t0, t1 = ray_box_rcp(g0x, g0y, g0z, reciprocal(gdx), reciprocal(gdy), reciprocal(gdz), bx[0], bx[1],
                                     bx[2], bx[3], bx[4], bx[5], near, far)
                nx, ny, nz = proto_dims[p, 0], proto_dims[p, 1], proto_dims[p, 2]
                base = proto_off[p]
                g = gamma[p] * dlen * dt
                t = t0 + 0.5 * dt
                while t < t1 and tau < 11.5:
                    i, j, k, fx, fy, fz = cell_inside(nx, ny, nz, g0x + t * gdx, g0y + t * gdy, g0z + t * gdz)
                    tau += g * gather(density, base + (i * ny + j) * nz + k, 1, 0, nz, ny * nz, fx, fy, fz)
                    n_s += 1
                    t += dt
            acc += math.exp(-tau)
        counts[row] = n_s
        total += acc
    return total


def plain_march_rate(stage_file, frame, repeats=2):
    """Samples per second of _plain_march over the frame's camera rays and trees,
    at the reference's own camera step (the best of `repeats` runs)."""
    from sylva.kernels.camera import camera_of
    from sylva.method import packing

    from sylva.render import volume
    stage = scene_index.open_stage(ROOT / stage_file)
    scene = scene_index.read_scene(stage, frame)
    forest = packing.pack(scene)
    dt = volume.DEFAULTS["step"] * forest.min_spacing
    cam = scene.camera
    camera = camera_of(cam, cam.width, cam.height)
    grids = packing.grids(forest)
    counts = np.zeros(cam.height, np.int64)
    small = camera_of(cam, 8, 8)
    _plain_march(small, dt, grids, forest.bvh, np.zeros(8, np.int64))      # compile
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        _plain_march(camera, dt, grids, forest.bvh, counts)
        best = max(best, counts.sum() / (time.perf_counter() - t0))
    return best, int(counts.sum())


def render(stage_file, frame, res=None, settings=None, cache=None):
    from sylva.render import volume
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
    from sylva.cache import Cache

    cache = Cache()
    forest_s, forest, color = render("sample_stages/forest.usda", 1, cache=cache)
    _, grid, grid_color = render("sample_stages/forest.usda", 1, settings={"sky_shadows": "grid"}, cache=cache)
    samples = forest["samples"] + forest["light_samples"]
    seconds = forest["render_seconds"] + forest["light_seconds"]
    sps = samples / seconds
    fetch = random_fetch_rate()
    ceiling, ceiling_samples = plain_march_rate("sample_stages/forest.usda", 1)
    camera_rate = forest["samples"] / forest["render_seconds"]
    result = {
        # the headline: the camera pass (what a frame pays; the auto method's volume part)
        # against a plain one-channel trilinear march over the same grids and rays
        "camera_samples_per_second": camera_rate,
        "plain_march_samples_per_second": ceiling,
        "plain_march_samples": ceiling_samples,
        "camera_over_ceiling": camera_rate / ceiling,
        "camera_target_over_ceiling": 0.5,
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": numba.get_num_threads(),
                    "python": sys.version.split()[0], "numba": numba.__version__},
        "samples_per_second": sps,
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
    print(f"camera pass: {camera_rate / 1e6:.1f} M samples/s against a plain trilinear march's "
          f"{ceiling / 1e6:.1f} M on the same rays and grids ({camera_rate / ceiling:.2f} of that ceiling; "
          f"target 0.5); the light pass apart: {result['light_samples_per_second'] / 1e6:.1f} M samples/s")
    print(f"reference: {sps / 1e6:.1f} M trilinear samples/s on {numba.get_num_threads()} threads "
          f"({sps / TARGET:.2f}x the 180 M target, {sps / fetch:.2f}x the random-fetch rate); "
          f"forest frame {forest_s:.2f} s, tree frame {tree_s:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
