"""Two builds of Sylva, frame for frame: the seconds a frame of each method,
side by side, for a change that must not change speed (a refactor).

    .venv/bin/python benchmarks/ab_frames.py --a /path/to/old/checkout [--b .] [--repeats 3]
        [--methods volume-draft,blend,paper] [--frames 41:52] [--res 1280 720]

Each side is a checkout with its own .venv (`sylva` installed from it, its
kernels compiled: `sylva warm` runs first on each side, untimed). Per method
and repeat the two sides render the same consecutive frames of the sample
forest into fresh folders, in turn (A B, then B A: interleaved, the order
alternating), sharing one bake made beforehand; a run's seconds a frame is
the median interval between its frames' files (what a frame costs once the
process is set up, as benchmarks/frontier.py measures a shot), and its
kernel's seconds a frame the median of its frames' `render_seconds` (the EXR
header's sylva:timings: the render kernel alone). Prints per method the
median over repeats of each side and of the B / A ratios taken pair by pair, and writes benchmarks/results/ab_frames.json. The frames'
pixels are compared too (the largest difference, 0 for a pure refactor).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
METHODS = {
    "volume-draft": ["--method", "volume", "--quality", "draft"],
    "volume-preview": ["--method", "volume", "--quality", "preview"],
    "blend": ["--method", "impostor", "--impostor-mode", "blend"],
    "paper": ["--method", "impostor", "--impostor-mode", "paper"],
}


def sylva(side: Path) -> Path:
    exe = side / ".venv" / "bin" / "sylva"
    if not exe.exists():
        raise SystemExit(f"--a/--b: {side}: no .venv/bin/sylva (make the checkout's venv first)")
    return exe


def commit(side: Path) -> str:
    r = subprocess.run(["git", "-C", str(side), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(side), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return (r.stdout.strip() or "?") + ("+changes" if dirty else "")


def render(side: Path, words: list, frames: str, res, out: Path, bake: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    stage = side / "sample_stages" / "forest.usda"
    # frames written cheaply (no compression, no preview PNG): the kernels' time, not the writer's
    argv = [str(sylva(side)), "render", str(stage), "--frames", frames, "--res", str(res[0]), str(res[1]), "-q",
            "-o", str(out / "f.####.exr"), "--bake-dir", str(bake), "--exr-compression", "none", "--no-preview",
            *words]
    t0 = time.time()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode:
        raise SystemExit(f"ab_frames: {' '.join(argv)}: exit {proc.returncode}\n{proc.stderr.strip()}")
    seconds = time.time() - t0
    files = sorted(out.glob("f.*.exr"))
    mtimes = [f.stat().st_mtime for f in files]
    gaps = np.diff(mtimes)
    # the render kernel's own seconds (the EXR header's sylva:timings), the frames after the first
    kernel = [header_seconds(f, "render_seconds") for f in files[1:]]
    return {"files": files, "process_seconds": seconds, "frame_seconds": float(np.median(gaps)) if len(gaps) else None,
            "kernel_seconds": float(np.median(kernel)) if kernel else None}


def header_seconds(path: Path, key: str) -> float:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    value = inp.spec().getattribute("sylva:timings")
    inp.close()
    return float(json.loads(value)[key])


def pixels(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    data = inp.read_image(format="float")
    inp.close()
    return np.asarray(data)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="the baseline checkout")
    ap.add_argument("--b", type=Path, default=ROOT, help="the changed checkout (default: this one)")
    ap.add_argument("--methods", default="volume-draft,blend,paper")
    ap.add_argument("--frames", default="41:52", help="first:last, consecutive")
    ap.add_argument("--res", nargs=2, type=int, default=(1280, 720))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS:
            raise SystemExit(f"--methods: {m!r} is not one of {', '.join(METHODS)}")
    a, b = args.a.resolve(), args.b.resolve()
    sides = {"a": a, "b": b}
    for s in sides.values():
        sylva(s)
    first, last = (int(x) for x in args.frames.split(":"))
    frames = f"{first}:{last}"
    tmp = Path(tempfile.mkdtemp(prefix="sylva-ab-"))
    try:
        for name, side in sides.items():
            print(f"ab_frames: {name} = {side} ({commit(side)}): sylva warm", flush=True)
            subprocess.run([str(sylva(side)), "warm"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        bake = tmp / "bake"
        # the shared bake (and every kernel's first load), untimed: one frame with each impostor mode from A
        for m in methods:
            if "impostor" in METHODS[m]:
                render(a, METHODS[m], f"{first}", args.res, tmp / "warm" / m, bake)
        result = {"date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                  "a": {"path": str(a), "commit": commit(a)}, "b": {"path": str(b), "commit": commit(b)},
                  "frames": [first, last], "resolution": list(args.res), "repeats": args.repeats, "methods": {}}
        for m in methods:
            runs, kernel = {"a": [], "b": []}, {"a": [], "b": []}
            diff = 0.0
            for k in range(args.repeats):
                order = ("a", "b") if k % 2 == 0 else ("b", "a")
                got = {}
                for s in order:
                    got[s] = render(sides[s], METHODS[m], frames, args.res, tmp / m / f"{s}{k}", bake)
                    runs[s].append(got[s]["frame_seconds"])
                    kernel[s].append(got[s]["kernel_seconds"])
                for fa, fb in zip(got["a"]["files"], got["b"]["files"]):
                    diff = max(diff, float(np.abs(pixels(fa) - pixels(fb)).max()))
                for s in order:
                    shutil.rmtree(tmp / m / f"{s}{k}", ignore_errors=True)
            ratios = [rb / ra for ra, rb in zip(runs["a"], runs["b"])]
            k_ratios = [rb / ra for ra, rb in zip(kernel["a"], kernel["b"])]
            row = {"a_frame_seconds": runs["a"], "b_frame_seconds": runs["b"], "ratios_b_over_a": ratios,
                   "median_a": float(np.median(runs["a"])), "median_b": float(np.median(runs["b"])),
                   "median_ratio": float(np.median(ratios)), "a_kernel_seconds": kernel["a"],
                   "b_kernel_seconds": kernel["b"], "kernel_ratios_b_over_a": k_ratios,
                   "median_kernel_ratio": float(np.median(k_ratios)), "max_pixel_difference": diff}
            result["methods"][m] = row
            print(f"ab_frames: {m}: A {row['median_a']:.3f} s a frame, B {row['median_b']:.3f} s, B/A "
                  f"{row['median_ratio']:.3f} (pairs {', '.join(f'{r:.3f}' for r in ratios)}); the kernel alone B/A "
                  f"{row['median_kernel_ratio']:.3f} (pairs {', '.join(f'{r:.3f}' for r in k_ratios)}); largest pixel "
                  f"difference {diff:g}", flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        out = RESULTS / "ab_frames.json"
        part = out.with_suffix(".part")
        part.write_text(json.dumps(result, indent=1) + "\n")
        os.replace(part, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
