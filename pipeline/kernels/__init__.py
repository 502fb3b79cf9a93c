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
import numba.core.compiler
from numba.core import cgutils, types
from numba.extending import intrinsic


def _cache_dir() -> str:
    """Numba's on-disk cache, in a folder named by a hash of every kernel
    source: numba checks only the defining file's time stamp, so a kernel that
    inlines a helper from another file would otherwise keep a stale compiled
    copy after that file changes. Under NUMBA_CACHE_DIR when it is set."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for f in sorted(here.glob("*.py")):
        h.update(f.name.encode()), h.update(f.read_bytes())
    h.update(os.environ.get("SYLVA_NUMBA_INLINE", "").encode())     # the inlining policy (below)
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
# Helpers are inlined into their callers' numba IR (NJIT_INLINE; the
# environment's SYLVA_NUMBA_INLINE=never makes them calls, for experiments):
# numba calls are not inlined by LLVM, and the blend kernel with every helper
# a call ran 2x slower (0.93 against 0.48 s for a 1280x720 forest frame).
#
# A parallel kernel's loop body may be a function of its own, called from the
# prange loop (NJIT_TILE: the volume and blend kernels' tiles). numba's parfor
# passes then see a loop of one call: on the inlined bodies they took most of
# the compile (render_volume: 87 of 138 s, parfor fusion 34 s, parfor lowering
# 42 s; render_blended: 92 of 128 s, parfor fusion 37 s, lowering 46 s, both
# mostly simplifying the loop's IR). The body keeps what numba gives a
# parallel loop's body: numpy's error model (no zero-division checks; with
# Python's the split kernel ran 1.1-1.4x slower), the noalias flag, and
# arrays without reference counts (borrow, below); its pixels are bit-identical.
_POLICY = os.environ.get("SYLVA_NUMBA_INLINE", "")
NJIT_INLINE = dict(NJIT, inline="never" if _POLICY == "never" else "always")


class _NoAliasCompiler(numba.core.compiler.Compiler):
    """numba's compiler with its `noalias` flag set, as numba sets it on a
    parallel loop's body whose alias analysis finds no overlapping arrays. The
    kernels never pass one array as two arguments that either writes."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return super().define_pipelines()


NJIT_TILE = dict(NJIT, error_model="numpy", pipeline_class=_NoAliasCompiler)


def _borrow_value(context, builder, typ, val):
    if isinstance(typ, types.Array):
        ary = context.make_array(typ)(context, builder, value=val)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(typ, types.BaseTuple):
        for i, t in enumerate(typ.types):
            member = _borrow_value(context, builder, t, builder.extract_value(val, i))
            val = builder.insert_value(val, member, i)
    return val


@intrinsic
def _borrow(typingctx, value):
    def codegen(context, builder, signature, args):
        return _borrow_value(context, builder, signature.args[0], args[0])

    return value(value), codegen


def borrow(value):
    """value (an array, or a tuple or named tuple of arrays and scalars, nested)
    with its arrays' reference counts left out: the same data, shape and
    strides, no meminfo. A tile function (NJIT_TILE) takes its arguments
    through it, as numba's parallel loop bodies get theirs: every array a
    helper inlined into the tile is handed is otherwise counted up and down
    around the call, two atomic operations each on counts the other threads'
    tiles touch too. On the blend kernel that made the split tile 1.4x
    slower a frame than the loop body (0.42 against 0.30 s, the forest's
    frame 1 at 1280x720); borrowed, 0.91x its time over three frames
    (interleaved in one process). Only for arrays the caller holds for the
    whole call, never for one the function returns or keeps."""
    return value


@intrinsic
def _keep(typingctx, value):
    def codegen(context, builder, signature, args):
        return context.get_dummy_value()

    return types.none(value), codegen


def keep(value):
    """Nothing, but a use of value: numba drops an array's reference after its
    variable's last use, so a tile that hands its own scratch arrays on
    borrowed (borrow: a ray function reads them once a ray, and unpacking owned
    arrays from a tuple counts each up and down, atomically, every time) calls
    keep(scratch) after the last borrowed use to hold them until then."""
    return None


if not numba.config.DISABLE_JIT:
    borrow = _borrow        # noqa: F811  (plain Python: the identity above)
    keep = _keep            # noqa: F811

COMPILE_SECONDS = 160     # every kernel from an empty cache, one after another (benchmarks/results/compile.json)


def announce_compiles(say=None) -> None:
    """Say on stderr when numba compiles a kernel that its cache lacks: one
    line the first time (the wait is once per machine and source), then a line
    per kernel as it is done. Installed once per process; cache hits say nothing."""
    import sys
    import time

    from numba.core import event as ev

    if getattr(announce_compiles, "installed", False):
        return
    announce_compiles.installed = True
    say = say or (lambda m: print(m, file=sys.stderr, flush=True))
    state = {"depth": 0, "n": 0, "t0": 0.0, "first": True}

    class _Listener(ev.Listener):
        def on_start(self, event):
            if state["depth"] == 0:
                if state["first"]:
                    state["first"] = False
                    say(f"sylva: compiling the render kernels, once per machine (numba, cached under "
                        f"{numba.config.CACHE_DIR}): about {COMPILE_SECONDS} s in all")
                state["t0"] = time.perf_counter()
            state["depth"] += 1

        def on_end(self, event):
            state["depth"] -= 1
            if state["depth"] == 0:
                state["n"] += 1
                f = event.data["dispatcher"].py_func
                name = f"{f.__module__.rsplit('.', 1)[-1]}.{f.__qualname__}"
                say(f"sylva: compiled {name} ({time.perf_counter() - state['t0']:.0f} s; kernel {state['n']})")

    ev.register("numba:compile", _Listener())
