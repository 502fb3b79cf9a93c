"""Deep pixels: what a ray composites, kept as depth-sorted samples.

A deep sample holds premultiplied colour (r, g, b), alpha and a front and back
camera depth (OpenEXR's Z and ZBack): a volume segment spans its stretch of
the ray, a billboard texel or a surface is a point (Z = ZBack). The renderers
push samples front to back as they composite them; a sample is merged into the
one before it ("over": the earlier one in front) when the two touch and the
earlier is still thinner than MERGE_ALPHA, or when the pixel already holds its
`cap` samples. Merging is exact for the flattened pixel (over is associative),
so flattening the deep pixel gives the flat pixel; within a merged volume
sample a compositor assumes the opacity spread as in a uniform medium.

samples: (rows, W, cap, 6) float32, r g b a z zback; count: (rows, W) int32.

The method in the project's words: docs/method.md, section 7.
"""
from __future__ import annotations

import numba

from . import NJIT_INLINE

MERGE_ALPHA = 0.05     # a volume sample grows until it is this opaque (up to ~60 over an opaque ray)


@numba.njit(**NJIT_INLINE)
def deep_add(samples, count, row, col, cap, z0, z1, r, g, b, a):
    """Append one sample behind the pixel's others, or merge it into the last."""
    n = count[row, col]
    if n > 0:
        j = n - 1
        pa = samples[row, col, j, 3]
        touching = z0 <= samples[row, col, j, 5] * (1.0 + 1e-6) + 1e-9
        if n >= cap or (touching and pa < MERGE_ALPHA and z1 > z0):
            k = 1.0 - pa
            samples[row, col, j, 0] += k * r
            samples[row, col, j, 1] += k * g
            samples[row, col, j, 2] += k * b
            samples[row, col, j, 3] = pa + k * a
            samples[row, col, j, 5] = max(samples[row, col, j, 5], z1)
            return
    samples[row, col, n, 0] = r
    samples[row, col, n, 1] = g
    samples[row, col, n, 2] = b
    samples[row, col, n, 3] = a
    samples[row, col, n, 4] = z0
    samples[row, col, n, 5] = z1
    count[row, col] = n + 1
