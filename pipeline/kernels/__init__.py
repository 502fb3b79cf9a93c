"""Numba kernels: raw arrays and scalars in, no pxr, no CLI.

JIT flags are defined once here; ``NUMBA_DISABLE_JIT=1`` runs the same code as
plain Python for coverage and debugging.
"""
NJIT = dict(nogil=True, cache=True, fastmath=False)
NJIT_PARALLEL = dict(NJIT, parallel=True)
