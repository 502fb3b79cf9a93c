#!/usr/bin/env python3
"""Render a few frames of the sample forest with each method through the CLI
and print a SHA-256 of every output's pixels (OpenImageIO reads, float32).

Run it before and after a change that must not change any frame (a refactor):
the two printouts must be the same, line for line.

    python .ci/frame_hashes.py [OUT_DIR] > before.txt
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
STAGE = ROOT / "sample_stages" / "forest.usda"
RUNS = [  # (name, extra CLI words): both methods, both impostor modes, several frames
    ("volume", ["--method", "volume", "--frames", "1,55"]),
    ("blend", ["--method", "impostor", "--impostor-mode", "blend", "--frames", "1,20,55,80"]),
    ("paper", ["--method", "impostor", "--impostor-mode", "paper", "--frames", "1,55,56"]),
]


def pixels_hash(path: Path) -> str:
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SystemExit(f"{path}: {oiio.geterror()}")
    data = np.ascontiguousarray(inp.read_image(format="float"))
    inp.close()
    return hashlib.sha256(data.tobytes()).hexdigest()[:16]


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="sylva-hashes-"))
    sylva = Path(sys.executable).parent / "sylva"
    for name, words in RUNS:
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        subprocess.run([str(sylva), "render", str(STAGE), "--res", "320", "180", "-q",
                        "-o", str(folder / "f.####.exr"), "--bake-dir", str(out / "bake"),
                        "--emit-dir", str(folder / "emit"), *words], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for exr in sorted(folder.glob("f.*.exr")):
            print(name, exr.name, pixels_hash(exr), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
