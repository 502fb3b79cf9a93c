"""Bilinear reads of the billboards' and cards' textures (numba, no pxr).

Textures are flat float32 arrays of (h, w, ch) images, one after another
(off: a texture's first value); a quad addresses its tile by a uv rect in
image convention (v down) and quad coordinates (s, u) in [-1, 1], u up.
"""
from __future__ import annotations

import numba

from . import NJIT_INLINE


@numba.njit(**NJIT_INLINE)
def texel(w, h, ch, off, rect, s, u):
    """Bilinear footprint at quad coordinates (s, u), clamped inside the tile rect:
    (index of the top-left texel's first value, x stride, y stride, fx, fy)."""
    x = (rect[0] + 0.5 * (s + 1.0) * (rect[2] - rect[0])) * w - 0.5
    y = (rect[1] + 0.5 * (1.0 - u) * (rect[3] - rect[1])) * h - 0.5
    x = min(max(x, rect[0] * w), rect[2] * w - 1.0)
    y = min(max(y, rect[1] * h), rect[3] * h - 1.0)
    i = min(int(x), w - 2) if w > 1 else 0
    j = min(int(y), h - 2) if h > 1 else 0
    return off + (j * w + i) * ch, ch if w > 1 else 0, w * ch if h > 1 else 0, x - i, y - j


@numba.njit(**NJIT_INLINE)
def lerp2(tex, b, sx, sy, fx, fy):
    return ((tex[b] * (1 - fx) + tex[b + sx] * fx) * (1 - fy)
            + (tex[b + sy] * (1 - fx) + tex[b + sy + sx] * fx) * fy)


@numba.njit(**NJIT_INLINE)
def sample(tex, off, w, h, ch, rect, s, u, c):
    """Bilinear channel c at quad coordinates (s, u), clamped inside the tile rect."""
    b, sx, sy, fx, fy = texel(w, h, ch, off, rect, s, u)
    return lerp2(tex, b + c, sx, sy, fx, fy)
