"""`sylva render --scheduler tcp://HOST:8786`: frames as tasks on a Dask cluster.

The client checks the arguments, bakes each tree asset as one task (impostors),
then submits one task per frame; a frame task emits its frame and renders it,
exactly as a local `sylva render --frames F` would (bakes are current by then,
so it only verifies them; clips are stitched under a lock). Workers need sylva
installed and the stage, bake and output folders at the same paths.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .errors import InputError


def _absolute(args) -> dict:
    d = dict(vars(args))
    d.pop("func", None)
    for key in ("stage", "output", "bake_dir", "emit_dir"):
        if d.get(key):
            d[key] = os.path.abspath(str(d[key]))
    d["scheduler"] = None
    d["quiet"] = True
    return d


def _bake_task(argd: dict, frames_spec: str, asset: str, bake_dir: str) -> str:
    from . import bake

    results = bake.bake(argd["stage"], frames_spec, assets=[asset], bake_dir=bake_dir, camera=argd["camera"],
                        resolution=argd["res"], settings=argd["settings"], out=lambda m: None)
    return f"{asset}: " + ("baked" if results and results[0].baked else "up to date")


def _frame_task(argd: dict, frame: float) -> list[str]:
    from . import render

    args = argparse.Namespace(**{**argd, "frames": f"{frame:g}"})
    stage, frames, method, out_dir = render.plan(args)
    return [str(p) for p in render.render_frames(args, stage, frames, method, out_dir)]


def render(args, frames, method, out_dir: Path) -> list[Path]:
    from distributed import Client, as_completed

    try:
        client = Client(args.scheduler, timeout="15s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {args.scheduler}: cannot reach the Dask scheduler ({exc})") from exc
    except Exception as exc:   # something answered, not in Dask's protocol (a garbage length is a MemoryError)
        raise InputError(f"--scheduler {args.scheduler}: what answers there is not a Dask scheduler "
                         f"({type(exc).__name__})") from exc
    argd = _absolute(args)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    with client:
        if method == "impostor":
            from . import bake, scene_index

            stage = scene_index.open_stage(args.stage)
            assets = sorted({g.asset for g in scene_index.read_scene(
                stage, frames[0], camera=args.camera, resolution=args.res, settings=args.settings).prototypes})
            bake_dir = argd.get("bake_dir") or str(out_dir / "bake")
            argd["bake_dir"] = bake_dir
            path_frames = bake.frames_of(stage, None)
            spec = ",".join(f"{f:g}" for f in sorted({*path_frames, *frames}))
            for fut in as_completed([client.submit(_bake_task, argd, spec, a, bake_dir, pure=False)
                                     for a in assets]):
                say(f"bake: {fut.result()}")
        futures = [client.submit(_frame_task, argd, f, pure=False) for f in frames]
        written = []
        for n, fut in enumerate(as_completed(futures), 1):
            written.extend(Path(p) for p in fut.result())
            if not args.quiet:
                print(f"ALF_PROGRESS {int(100 * n / len(futures))}%", file=sys.stderr, flush=True)
    return sorted(written)
