"""The farm: one shot rendered here and on a Dask cluster of 1 and 2 worker processes.

    python benchmarks/farm.py [--frames 41:64] [--res 640 360] [--chunks 1,3,6,12] [--methods impostor,volume]

For each method, the frames as a user renders them: `sylva render` here (one
process), then `sylva render --scheduler` on a distributed.LocalCluster of 1
and 2 worker processes behind nannies, chunks of the default size; for the
impostor also every chunk size of --chunks on 2 workers. Each side is timed as
the whole command (wall clock), so what a chunk pays once (its shot: bakes,
cards and shadow maps; the reference's light pass) counts where it is paid.
Every side starts the same way: the numba kernels compiled and the bake made
(with the ground's sky maps kept beside it) by a warm-up render before any timing, then fresh processes (the local
command; the cluster's workers restarted before each run), which load the
cached kernels and read the bake. Workers share the machine's cores: with 2
workers each runs its kernels on half of them.

Writes benchmarks/results/farm.json: per run seconds, frames a minute and the
ratio to the local render of the same frames; its last lines say which chunk
size was fastest.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "sample_stages" / "forest.usda"


def _run(cmd, env=None) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stderr[-2000:]}")
    return seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", default="41:64")
    ap.add_argument("--res", nargs=2, type=int, default=(640, 360))
    ap.add_argument("--chunks", default="1,3,6,12")
    ap.add_argument("--methods", default="impostor,volume")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "farm.json"))
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    from sylva.io import framespec
    from sylva.jobs.cluster import chunk_size

    n_frames = len(framespec.parse_frames(args.frames))
    cores = os.cpu_count() or 1
    results = {"frames": args.frames, "n_frames": n_frames, "resolution": list(args.res), "cores": cores,
               "methods": {}, "measured": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bake_dir = tmp / "bake"
        base = [sys.executable, "-m", "sylva", "render", str(STAGE), "--res", *map(str, args.res), "-q",
                "--bake-dir", str(bake_dir)]
        for method in args.methods.split(","):
            cmd = [*base, "--method", method]
            _run([*cmd, "--frames", f"{framespec.parse_frames(args.frames)[0]:g}",
                  "-o", str(tmp / "warm" / "f.####.exr")])
            runs = []
            t = _run([*cmd, "--frames", args.frames, "-o", str(tmp / method / "local" / "f.####.exr")])
            runs.append({"where": "local", "workers": 0, "chunk": n_frames, "seconds": t})
            print(f"{method:8s} local              {t:7.1f} s  {60 * n_frames / t:6.1f} frames/min", flush=True)
            for workers in (1, 2):
                threads = str(max(1, cores // workers))
                chunk_list = ["auto"] + ([c for c in args.chunks.split(",")] if method == "impostor" and
                                         workers == 2 else [])
                with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40,
                                  env={"NUMBA_NUM_THREADS": threads}) as cluster, Client(cluster) as client:
                    for chunk in chunk_list:
                        client.restart()
                        out = tmp / method / f"w{workers}c{chunk}" / "f.####.exr"
                        t = _run([*cmd, "--frames", args.frames, "--scheduler", cluster.scheduler_address,
                                  "--chunk", chunk, "-o", str(out)])
                        size = chunk_size(chunk, n_frames, workers)
                        runs.append({"where": "cluster", "workers": workers, "chunk": size, "chunk_option": chunk,
                                     "numba_threads": int(threads), "seconds": t})
                        print(f"{method:8s} {workers} worker(s) chunk {chunk:>4s} {t:7.1f} s  "
                              f"{60 * n_frames / t:6.1f} frames/min", flush=True)
            local = runs[0]["seconds"]
            for r in runs:
                r["frames_per_minute"] = 60 * n_frames / r["seconds"]
                r["ratio_to_local"] = local / r["seconds"]
            results["methods"][method] = runs
            results["measured"][method] = time.strftime("%Y-%m-%d %H:%M")
    imp = [r for r in results["methods"].get("impostor", []) if r["workers"] == 2]
    if imp:
        best = max(imp, key=lambda r: r["frames_per_minute"])
        results["fastest_chunk_2_workers"] = best["chunk"]
        print(f"impostor on 2 workers: fastest chunk {best['chunk']} frames "
              f"({best['frames_per_minute']:.1f} frames/min, {best['ratio_to_local']:.2f}x local)")
    for method, runs in results["methods"].items():
        line = ", ".join(f"{r['where']}{'' if not r['workers'] else ' ' + str(r['workers']) + 'w c' + str(r['chunk'])}"
                         f" {r['ratio_to_local']:.2f}x" for r in runs)
        print(f"{method}: throughput against local: {line}")
    out = Path(args.out)
    if out.exists():       # a run of some methods keeps the others' last runs (each method's runs are side by side)
        old = json.loads(out.read_text())
        if old.get("frames") == results["frames"] and old.get("resolution") == results["resolution"]:
            results["methods"] = {**old.get("methods", {}), **results["methods"]}
            results["measured"] = {**old.get("measured", {}), **results["measured"]}
            results.setdefault("fastest_chunk_2_workers", old.get("fastest_chunk_2_workers"))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(results, indent=1))
    tmp_out.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
