"""A textured dome: radiance from a latitude-longitude map (numba, no pxr).

The map follows the OpenEXR convention that UsdLux's DomeLight adopts: in the
map's frame +Y is the pole, latitude 0 / longitude 0 is +Z, longitude pi/2 is
+X; the continuous pixel position of a direction is
x = (0.5 - longitude / 2 pi) (W - 1), y = (0.5 - latitude / pi) (H - 1), so the
first and last columns both lie on the seam at longitude +-pi. `frame` (3x3)
turns a world direction into the map's frame (the DomeLight's transform and
its pole axis, scene_index.dome_light).

A map is looked up bilinearly. What the light sums use is the map filtered
to their directions' spacing (filtered(): the mean over a spherical cap of
the solid angle each of K directions stands for), so K directions sample the
map's light, not K of its pixels.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from . import NJIT_INLINE


@numba.njit(**NJIT_INLINE)
def latlong_rgb(img, frame, wx, wy, wz):
    """Radiance (r, g, b) of map img (H, W, 3) in world direction w."""
    x = frame[0, 0] * wx + frame[0, 1] * wy + frame[0, 2] * wz
    y = frame[1, 0] * wx + frame[1, 1] * wy + frame[1, 2] * wz
    z = frame[2, 0] * wx + frame[2, 1] * wy + frame[2, 2] * wz
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0:
        return img[0, 0, 0], img[0, 0, 1], img[0, 0, 2]
    lat = math.asin(max(-1.0, min(1.0, y / n)))
    lon = math.atan2(x, z) if (x != 0.0 or z != 0.0) else 0.0
    h, w = img.shape[0], img.shape[1]
    px = (0.5 - lon / (2.0 * math.pi)) * (w - 1)
    py = (0.5 - lat / math.pi) * (h - 1)
    px = min(max(px, 0.0), w - 1.0)
    py = min(max(py, 0.0), h - 1.0)
    i = min(int(py), max(h - 2, 0))
    j = min(int(px), max(w - 2, 0))
    fy, fx = py - i, px - j
    i1, j1 = min(i + 1, h - 1), min(j + 1, w - 1)
    r = (img[i, j, 0] * (1 - fx) + img[i, j1, 0] * fx) * (1 - fy) + (img[i1, j, 0] * (1 - fx) + img[i1, j1, 0] * fx) * fy
    g = (img[i, j, 1] * (1 - fx) + img[i, j1, 1] * fx) * (1 - fy) + (img[i1, j, 1] * (1 - fx) + img[i1, j1, 1] * fx) * fy
    b = (img[i, j, 2] * (1 - fx) + img[i, j1, 2] * fx) * (1 - fy) + (img[i1, j, 2] * (1 - fx) + img[i1, j1, 2] * fx) * fy
    return r, g, b


def directions(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (map frame) of a lat-long map's pixel centres, (h, w, 3),
    and each pixel's solid angle (h, w), under the OpenEXR convention."""
    lat = (0.5 - np.arange(h) / max(h - 1, 1)) * np.pi
    lon = (0.5 - np.arange(w) / max(w - 1, 1)) * 2 * np.pi
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], axis=-1)
    # a pixel spans half a step either side, clipped at the poles; the first
    # and last columns share the seam, so each spans half a step
    step = np.pi / max(h - 1, 1)
    band = np.sin(np.minimum(lat + step / 2, np.pi / 2)) - np.sin(np.maximum(lat - step / 2, -np.pi / 2))
    dlon = np.full(w, 2 * np.pi / max(w - 1, 1))
    dlon[[0, -1]] *= 0.5
    return d, band[:, None] * dlon[None, :]


def mean_radiance(img: np.ndarray) -> np.ndarray:
    """The map's radiance averaged over the sphere (rgb)."""
    _, sa = directions(*img.shape[:2])
    return (img * sa[..., None]).sum((0, 1)) / sa.sum()


def filtered(img: np.ndarray, k: int) -> np.ndarray:
    """The map's mean over a cap of solid angle pi / k about each direction (a
    quarter of each direction's share: half its radius), as a lat-long map
    fine enough to hold it (about 4 pixels across a cap). A cap mean keeps the
    map's mean over the sphere and scales its smooth variation little (a
    linear one by (1 + cos) / 2 of the cap's half-angle: 0.996 at k = 64),
    while a feature finer than the directions' spacing is spread over the
    cap instead of being hit or missed by a direction."""
    cap = math.acos(max(-1.0, 1.0 - 0.5 / k))           # half-angle of a cap of pi / k
    h = int(min(img.shape[0], max(8, math.ceil(2 * math.pi / cap))))
    src_h = min(img.shape[0], 128)                      # the source, averaged down first
    src = shrink(img, src_h)
    d_src, sa = directions(*src.shape[:2])
    d_src, w_src = d_src.reshape(-1, 3), (src * sa[..., None]).reshape(-1, 3)
    sa = sa.reshape(-1)
    d_out, _ = directions(h, 2 * h)
    out = np.empty((h, 2 * h, 3), np.float32)
    cos_cap = math.cos(cap)
    for i in range(h):
        inside = (d_out[i] @ d_src.T) >= cos_cap          # (2h, n)
        area = inside @ sa
        out[i] = (inside @ w_src) / np.maximum(area, 1e-30)[:, None]
    return out


def shrink(img: np.ndarray, h: int) -> np.ndarray:
    """The map averaged down to about h rows (whole-pixel blocks; the same map
    when it is no taller)."""
    f = max(1, img.shape[0] // h)
    if f == 1:
        return np.ascontiguousarray(img, np.float32)
    hh, ww = img.shape[0] // f, img.shape[1] // f
    return img[:hh * f, :ww * f].reshape(hh, f, ww, f, 3).mean((1, 3)).astype(np.float32)


_FILTERED: dict = {}      # (dome key, k) -> filtered map: a shot's frames share them


def arrays(dome, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(frame, the map filtered for k directions) of a records.Dome, or
    placeholders (identity, one black texel) without one."""
    if dome is None:
        return np.eye(3), np.zeros((1, 1, 3), np.float32)
    key = (dome.key, int(k))
    if key not in _FILTERED:
        if len(_FILTERED) > 8:
            _FILTERED.clear()
        _FILTERED[key] = filtered(dome.texture, int(k))
    return np.ascontiguousarray(dome.frame, np.float64), _FILTERED[key]


def radiance_at(dome, k: int, dirs: np.ndarray) -> np.ndarray:
    """(n, 3) radiance of the map filtered for k directions at world directions dirs."""
    frame, img = arrays(dome, k)
    return np.array([latlong_rgb(img, frame, *map(float, d)) for d in dirs], np.float64)


def lights(scene, background=None, samples: int = 64, surfaces: int = 64, local=None):
    """camera.Lights of a scene record: the sun, the dome's radiance (1 with a
    textured dome, whose light the sums and maps then carry), what escaping
    rays see (background: a colour; None: the dome itself), and a textured
    dome's map: as seen, and filtered for `samples` (a camera sample's own
    sums) and `surfaces` directions (a surface point's); local: the local
    lights as the impostor kernels approximate them (an ImpostorLights,
    scene/local_lights.for_impostors; None: none, the volume kernel takes its own)."""
    from .camera import Lights

    dome = getattr(scene, "dome", None)
    sky = np.asarray(scene.sky, np.float64)
    bg = sky if background is None else np.asarray(background, np.float64)
    frame, env_sky = arrays(dome, samples)
    _, env_surf = arrays(dome, surfaces)
    env_bg = dome.texture if dome is not None else np.zeros((1, 1, 3), np.float32)
    if local is None:
        no = np.zeros((0, 11), np.float64)      # local_lights.IMPOSTOR_VALUES a row
        ground, trees, scale, base = no, no, np.zeros(3), 0
    else:
        ground, trees, scale, base = local.ground, local.trees, local.scale, local.base
    return Lights(np.asarray(scene.sun.direction, np.float64), np.asarray(scene.sun.irradiance, np.float64),
                  np.ones(3) if dome is not None else sky, bg, dome is not None, dome is not None and background is None,
                  frame, env_bg, env_sky, env_surf, ground, trees, np.asarray(scale, np.float64), int(base))
