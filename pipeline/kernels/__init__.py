"""Numba kernels: raw arrays and scalars in, no pxr, no CLI.

JIT flags are defined once here; ``NUMBA_DISABLE_JIT=1`` runs the same code as
plain Python for coverage and debugging.

Fast-math: only the flags that keep inf and NaN semantics (the kernels use
inf for "no depth" and 1e30 for "unbounded"): contraction into FMA,
reassociation (vectorised reductions), reciprocal approximations of
divisions by the same value, and no signed zeros. No 'nnan'/'ninf'.

Arguments come grouped in named tuples (camera.Camera, grid.Grids, bvh.Bvh,
...). Two rules of numba's parallel loops (prange) for them, measured with
numba 0.68: a loop may read the arrays of a tuple it captures, but what it
writes must go to arrays bound to plain names before the loop (a write
through a captured tuple is lost); and it cannot capture a tuple nested in a
tuple (a compile error), so such tuples (the shadow maps) stay arguments of
their own. Reading through a captured tuple also cost the blend kernel 6%
(0.823 against 0.773 s for three 1280x720 frames): the impostor kernels bind
the tuples' arrays to plain names before the loop and build the small tuples
their helpers take inside it.
"""
import hashlib
import os
import shutil
from pathlib import Path

import numba


def _cache_dir() -> str:
    """Numba's on-disk cache, in a folder named by a hash of every kernel
    source: numba checks only the defining file's time stamp, so a kernel that
    inlines a helper from another file would otherwise keep a stale compiled
    copy after that file changes. Under NUMBA_CACHE_DIR when it is set."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for f in sorted(here.glob("*.py")):
        h.update(f.name.encode()), h.update(f.read_bytes())
    base = Path(os.environ.get("NUMBA_CACHE_DIR") or str(here / "__pycache__"))
    mine = base / f"sylva-{h.hexdigest()[:16]}"
    for old in base.glob("sylva-*"):          # caches of earlier sources: never read again
        if old != mine:
            shutil.rmtree(old, ignore_errors=True)
    return str(mine)


numba.config.CACHE_DIR = _cache_dir()
FASTMATH = {"contract", "reassoc", "nsz", "arcp"}
NJIT = dict(nogil=True, cache=True, fastmath=FASTMATH)
NJIT_PARALLEL = dict(NJIT, parallel=True)
