"""Numba kernels: raw arrays and scalars in, no pxr, no CLI.

JIT flags are defined once here; ``NUMBA_DISABLE_JIT=1`` runs the same code as
plain Python for coverage and debugging.

Fast-math: only the flags that keep inf and NaN semantics (the kernels use
inf for "no depth" and 1e30 for "unbounded"): contraction into FMA,
reassociation (vectorised reductions), reciprocal approximations of
divisions by the same value, and no signed zeros. No 'nnan'/'ninf'.
"""
FASTMATH = {"contract", "reassoc", "nsz", "arcp"}
NJIT = dict(nogil=True, cache=True, fastmath=FASTMATH)
NJIT_PARALLEL = dict(NJIT, parallel=True)
