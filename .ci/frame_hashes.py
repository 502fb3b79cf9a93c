#!/usr/bin/env python3
"""Render frames with each method through the CLI and print a SHA-256 of
every output's pixels (OpenImageIO reads, float32; a deep EXR's every sample).

Run it before and after a change that must not change any frame (a refactor):
the two printouts must be the same, line for line.

    python .ci/frame_hashes.py [OUT_DIR [RUN ...]] > before.txt

(RUN: only these of the runs below, by name.)

What it renders: the sample forest with both methods and both impostor modes
over several frames, the same with deep output, and the single tree under
what a studio adds (a textured dome, a sphere light, a rect light), so that
every light path of the three render kernels is hashed.
"""
from __future__ import annotations

import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

ROOT = Path(__file__).resolve().parent.parent
FOREST = ROOT / "sample_stages" / "forest.usda"
TREE = ROOT / "sample_stages" / "single_tree.usda"
RUNS = [  # (name, stage, extra CLI words): both methods, both impostor modes, several frames
    ("volume", FOREST, ["--method", "volume", "--frames", "1,55"]),
    ("blend", FOREST, ["--method", "impostor", "--impostor-mode", "blend", "--frames", "1,20,55,80"]),
    ("paper", FOREST, ["--method", "impostor", "--impostor-mode", "paper", "--frames", "1,55,56"]),
    ("volume-deep", FOREST, ["--method", "volume", "--frames", "55", "--deep"]),
    ("blend-deep", FOREST, ["--method", "impostor", "--impostor-mode", "blend", "--frames", "55", "--deep"]),
    ("paper-deep", FOREST, ["--method", "impostor", "--impostor-mode", "paper", "--frames", "55", "--deep"]),
    ("lit-volume", "lit", ["--method", "volume", "--frames", "1"]),
    ("lit-blend", "lit", ["--method", "impostor", "--impostor-mode", "blend", "--frames", "1"]),
    ("lit-paper", "lit", ["--method", "impostor", "--impostor-mode", "paper", "--frames", "1"]),
]


def lit_stage(out: Path) -> Path:
    """The single tree with a textured lat-long dome, a sphere light and a
    rect light over it, authored in a layer over the sample stage."""
    from pxr import Gf, Sdf, Usd, UsdLux

    h, w = 32, 64
    la = (0.5 - (np.arange(h) + 0.5) / h)[:, None] * np.pi
    lo = ((np.arange(w) + 0.5) / w)[None, :] * 2 * np.pi
    sky = np.stack([0.4 + 0.3 * np.sin(la) * np.ones_like(lo), 0.5 + 0.2 * np.cos(lo) * np.ones_like(la),
                    0.6 + 0.1 * np.sin(2 * lo) * np.cos(la)], -1).astype(np.float32)
    tex = out / "sky.exr"
    o = oiio.ImageOutput.create(str(tex))
    o.open(str(tex), oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    o.write_image(np.ascontiguousarray(sky))
    o.close()
    path = out / "lit.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(str(TREE))
    layer.Save()
    stage = Usd.Stage.Open(str(path))
    dome = UsdLux.DomeLight(stage.GetPrimAtPath("/Lights/Sky"))
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(tex)))
    dome.CreateTextureFormatAttr("latlong")
    bulb = UsdLux.SphereLight.Define(stage, "/Lights/Bulb")
    bulb.AddTranslateOp().Set(Gf.Vec3d(2.0, -2.0, 3.0))
    bulb.CreateRadiusAttr(0.25)
    bulb.CreateIntensityAttr(800.0)
    card = UsdLux.RectLight.Define(stage, "/Lights/Card")
    card.AddTranslateOp().Set(Gf.Vec3d(-2.0, 1.0, 4.0))
    card.CreateWidthAttr(1.0)
    card.CreateHeightAttr(0.5)
    card.CreateIntensityAttr(300.0)
    stage.GetRootLayer().Save()
    return path


def pixels_hash(path: Path) -> str:
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SystemExit(f"{path}: {oiio.geterror()}")
    if inp.spec().deep:
        dd = inp.read_native_deep_image()
        h = hashlib.sha256()
        for p in range(dd.pixels):
            n = dd.samples(p)
            h.update(np.int32(n).tobytes())
            for c in range(dd.channels):
                h.update(np.array([dd.deep_value(p, c, j) for j in range(n)], np.float32).tobytes())
        inp.close()
        return h.hexdigest()[:16]
    data = np.ascontiguousarray(inp.read_image(format="float"))
    inp.close()
    return hashlib.sha256(data.tobytes()).hexdigest()[:16]


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="sylva-hashes-"))
    out.mkdir(parents=True, exist_ok=True)
    sylva = Path(sys.executable).parent / "sylva"
    only = set(sys.argv[2:])
    unknown = only - {r[0] for r in RUNS}
    if unknown:
        raise SystemExit(f"frame_hashes: no run {', '.join(sorted(unknown))} (runs: {', '.join(r[0] for r in RUNS)})")
    lit = None
    for name, stage, words in RUNS:
        if only and name not in only:
            continue
        if stage == "lit":
            lit = lit or lit_stage(out)
            stage, res = lit, ["--res", "128", "128"]
        else:
            res = ["--res", "320", "180"]
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        bake = out / ("bake-lit" if stage == lit else "bake")
        subprocess.run([str(sylva), "render", str(stage), *res, "-q",
                        "-o", str(folder / "f.####.exr"), "--bake-dir", str(bake),
                        "--emit-dir", str(folder / "emit"), *words], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for exr in sorted(folder.glob("f.*.exr")):
            print(name, exr.name, pixels_hash(exr), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
