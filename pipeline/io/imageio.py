"""Frame output: EXR through OpenImageIO (named channels, metadata in the
header) and a PNG preview, each written under a temporary name and renamed."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import files

CHANNELS = {"color": ("R", "G", "B"), "alpha": ("A",), "depth": ("Z",),
            # a bake atlas's colour from the dome alone (the blend mode's neighbour sky, method.md 6a)
            "sky": ("sky.R", "sky.G", "sky.B")}


def _write_image(path: Path, spec, pixels) -> Path:
    """Write pixels (an array, or a DeepData for a deep spec) with spec under a
    temporary name beside path, then rename."""
    import OpenImageIO as oiio

    def write(tmp):
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise InputError(f"{path}: cannot open for writing: {oiio.geterror()}")
        ok = out.write_deep_image(pixels) if spec.deep else out.write_image(pixels)
        out.close()
        if not ok:
            raise InputError(f"{path}: writing failed: {oiio.geterror()}")
    return _replacing_file(path, write)


def _replacing_file(path: Path, write) -> Path:
    """Call write(temporary) for a temporary beside path, then rename it to
    path; an OSError becomes an InputError naming path."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with files.replacing(path) as tmp:
            write(tmp)
    except OSError as exc:
        raise InputError(f"{path}: cannot write output: {exc.strerror or exc}") from exc
    return path


def camera_attributes(camera, fps: float, frame: float) -> dict:
    """The standard OpenEXR attributes compositing packages read to rebuild
    the shot, as (OpenImageIO type, value) by OpenImageIO name:

    worldToCamera (OIIO worldtocamera): world to RenderMan's left-handed camera
      space (x right, y up, z along the view, positive in front); USD's camera
      looks down its -z, so z flips.
    worldToNDC (worldtoNDC): world to NDC, (0, 0) the top left and (1, 1) the
      bottom right of the display window after the divide by w; z is depth
      mapped to [0, 1] between the clipping planes (perspective) so the matrix
      stays invertible.
    Both are Imath matrices: row vectors, p' = p M (the transpose of the
    column-vector matrices here). framesPerSecond (rational) and timeCode
    (SMPTE, hh:mm:ss:ff of the frame number at that rate, BCD-packed)."""
    from fractions import Fraction

    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    w2c = flip @ np.linalg.inv(np.asarray(camera.to_world, np.float64))
    h_ap, v_ap, f = camera.h_aperture, camera.v_aperture, camera.focal_length
    ox, oy = camera.h_offset / h_ap, camera.v_offset / v_ap
    near, far = camera.near, camera.far
    if camera.orthographic:
        depth = (far if np.isfinite(far) else 1e6) - near
        proj = np.array([[1.0 / h_ap, 0, 0, 0.5 - ox], [0, -1.0 / v_ap, 0, 0.5 + oy],
                         [0, 0, 1.0 / depth, -near / depth], [0, 0, 0, 1.0]])
    else:
        zz = (far / (far - near), -far * near / (far - near)) if np.isfinite(far) else (1.0, -near)
        proj = np.array([[f / h_ap, 0, 0.5 - ox, 0], [0, -f / v_ap, 0.5 + oy, 0], [0, 0, zz[0], zz[1]],
                         [0, 0, 1.0, 0]])
    w2ndc = proj @ w2c
    rate = Fraction(float(fps)).limit_denominator(1001) if fps and fps > 0 else Fraction(24)
    per_second = max(1, round(float(rate)))
    n = max(0, int(round(float(frame))))
    ff, secs = n % per_second, n // per_second
    hh, mm, ss = (secs // 3600) % 24, (secs // 60) % 60, secs % 60
    bcd = lambda v: ((v // 10) << 4) | (v % 10)  # noqa: E731
    packed = bcd(ff) | (bcd(ss) << 8) | (bcd(mm) << 16) | (bcd(hh) << 24)
    return {"worldtocamera": ("matrix", w2c.T.astype(np.float32).ravel().tolist()),
            "worldtoNDC": ("matrix", w2ndc.T.astype(np.float32).ravel().tolist()),
            "framesPerSecond": ("rational", [rate.numerator, rate.denominator]),
            "smpte:TimeCode": ("timecode", [packed, 0])}


EXR_COMPRESSIONS = ("zip", "zips", "piz", "rle", "none")     # the lossless ones, by OpenEXR's names


def write_exr(path, aovs: dict, vars_=("color", "alpha", "depth"), metadata: dict | None = None,
              half: bool = False, float_channels: tuple = (), standard: dict | None = None,
              compression: str = "zip") -> Path:
    """Write the AOVs named in vars_ as one EXR with channels R G B A Z (float,
    or half but for the channels named in float_channels); standard: more
    attributes by OpenImageIO name as (type, value), e.g. camera_attributes;
    compression: one of EXR_COMPRESSIONS."""
    planes, names = [], []
    for var in vars_:
        if var not in CHANNELS:
            raise InputError(f"render var {var!r} is not one Sylva makes; known: {', '.join(CHANNELS)}")
        data = np.asarray(aovs[var], np.float32)
        planes.append(data.reshape(data.shape[0], data.shape[1], -1))
        names.extend(CHANNELS[var])
    return write_exr_pixels(path, np.concatenate(planes, axis=2), names, metadata, half, float_channels, standard,
                            compression)


def write_exr_pixels(path, pixels: np.ndarray, names, metadata: dict | None = None, half: bool = False,
                     float_channels: tuple = (), standard: dict | None = None, compression: str = "zip") -> Path:
    """Write (H, W, N) pixels as an EXR with the N channel names, stored as
    float32, or as half floats but for the channels in float_channels; float32
    or float16 pixels are passed to OpenImageIO as they are (no copy)."""
    if compression not in EXR_COMPRESSIONS:
        raise InputError(f"EXR compression {compression!r}: one of {', '.join(EXR_COMPRESSIONS)}")
    import OpenImageIO as oiio

    path = Path(path)
    names = tuple(names)
    if pixels.dtype not in (np.float32, np.float16):
        pixels = pixels.astype(np.float32)
    pixels = np.ascontiguousarray(pixels)
    h, w, n = pixels.shape
    if half and any(c in float_channels for c in names) and not standard and compression == "zip":
        return _write_mixed(path, pixels, names, metadata, float_channels)
    spec = oiio.ImageSpec(w, h, n, oiio.HALF if half else oiio.FLOAT)
    spec.channelnames = names
    if half and any(c in float_channels for c in names):
        spec.channelformats = tuple(oiio.TypeDesc(oiio.FLOAT if c in float_channels else oiio.HALF) for c in names)
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if "Z" in names:
        spec.z_channel = names.index("Z")
    spec.attribute("compression", compression)
    for key, value in (metadata or {}).items():
        spec.attribute(f"sylva:{key}", header_value(value))
    for key, (type_name, value) in (standard or {}).items():
        spec.attribute(key, oiio.TypeDesc(type_name), value)
    return _write_image(path, spec, pixels)


def _write_mixed(path: Path, pixels: np.ndarray, names: tuple, metadata: dict | None, float_channels) -> Path:
    """write_exr_pixels of half channels but for float_channels, through the
    OpenEXR library itself: it takes each channel in its own type, where
    OpenImageIO converts mixed channel formats a pixel at a time (a bake's atlas,
    1792^2 x 8 channels: 0.5 s against 0.9-1.5 s). Same file: zip, scanlines,
    the same channels and sylva: attributes."""
    import OpenEXR

    channels = {c: np.ascontiguousarray(pixels[:, :, i], np.float32 if c in float_channels else np.float16)
                for i, c in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              **{f"sylva:{key}": header_value(value) for key, value in (metadata or {}).items()}}

    def write(tmp):
        with OpenEXR.File(header, channels) as exr:
            exr.write(str(tmp))
    return _replacing_file(path, write)


def header_value(value):
    """A metadata value as an EXR header attribute takes it: strings and floats as they
    are, whole numbers as int when they fit 32 bits (an EXR int attribute) and as float
    beyond (a heavy frame takes billions of samples), anything else as JSON text."""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, np.integer)):
        return int(value) if -2 ** 31 <= int(value) < 2 ** 31 else float(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    return value if isinstance(value, str) else json.dumps(value)


DEEP_CHANNELS = ("R", "G", "B", "A", "Z", "ZBack")


def write_deep_exr(path, count: np.ndarray, samples: np.ndarray, metadata: dict | None = None,
                   standard: dict | None = None) -> Path:
    """A deep scanline EXR (OpenImageIO's deep API): per pixel count[y, x] samples,
    taken in order from samples (N, 6: premultiplied R G B, A, Z, ZBack; camera
    depth, front to back), float channels R G B A Z ZBack; written under a
    temporary name and renamed."""
    import OpenImageIO as oiio

    path = Path(path)
    h, w = count.shape
    counts = np.ascontiguousarray(count, np.int64).ravel()
    if int(counts.sum()) != len(samples):
        raise ValueError(f"{path}: {len(samples)} deep samples for counts summing to {int(counts.sum())}")
    spec = oiio.ImageSpec(w, h, len(DEEP_CHANNELS), oiio.FLOAT)
    spec.channelnames = DEEP_CHANNELS
    spec.deep = True
    spec.alpha_channel = 3
    spec.z_channel = 4
    spec.attribute("compression", "zips")         # deep scanlines take ZIPS, RLE or none
    for key, value in (metadata or {}).items():
        spec.attribute(f"sylva:{key}", header_value(value))
    for key, (type_name, value) in (standard or {}).items():
        spec.attribute(key, oiio.TypeDesc(type_name), value)
    dd = oiio.DeepData()
    dd.init(h * w, len(DEEP_CHANNELS), [oiio.FLOAT] * len(DEEP_CHANNELS), list(DEEP_CHANNELS))
    values = np.asarray(samples, np.float64).tolist()
    set_n, set_v = dd.set_samples, dd.set_deep_value
    k = 0
    for pixel in np.flatnonzero(counts).tolist():
        n = int(counts[pixel])
        set_n(pixel, n)
        for j in range(n):
            row = values[k + j]
            for c in range(6):
                set_v(pixel, c, j, row[c])
        k += n
    return _write_image(path, spec, dd)


def read_deep_exr(path) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(count (H, W), samples (N, channels) in pixel order, channel names) of a deep EXR."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        if not spec.deep:
            raise InputError(f"{path}: not a deep image")
        dd = inp.read_native_deep_image()
    finally:
        inp.close()
    names = tuple(spec.channelnames)
    count = np.array([dd.samples(p) for p in range(dd.pixels)], np.int64)
    rows = [[dd.deep_value(p, c, j) for c in range(len(names))] for p in np.flatnonzero(count).tolist()
            for j in range(int(count[p]))]
    return count.reshape(spec.height, spec.width), np.asarray(rows, np.float32).reshape(-1, len(names)), names


def read_exr(path) -> tuple[dict, dict]:
    """(channels by name as (H, W) float32, header attributes) of an EXR."""
    pixels, names, attrs = read_exr_pixels(path)
    return {name: pixels[:, :, i] for i, name in enumerate(names)}, attrs


def read_exr_pixels(path) -> tuple[np.ndarray, tuple, dict]:
    """(pixels (H, W, N) float32, the N channel names, header attributes) of an EXR."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise InputError(f"{path}: truncated or corrupt image")
    return pixels.reshape(spec.height, spec.width, -1), tuple(spec.channelnames), \
        {a.name: a.value for a in spec.extra_attribs}


def rgbaz(pixels: np.ndarray, names: tuple) -> np.ndarray | None:
    """The pixels as (H, W, 5) R G B A Z, or None without those channels."""
    if names[:5] == tuple("RGBAZ"):
        return pixels[:, :, :5]
    if not set("RGBAZ") <= set(names):
        return None
    return np.stack([pixels[:, :, names.index(c)] for c in "RGBAZ"], axis=-1)


def to_display(rgb: np.ndarray) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB (clipped), for previews."""
    x = np.clip(np.nan_to_num(rgb, nan=0.0), 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def write_png(path, rgb: np.ndarray) -> Path:
    """A PNG preview of linear colour (display-encoded)."""
    return write_png_pixels(path, to_display(rgb))


def write_png_pixels(path, pixels: np.ndarray) -> Path:
    """(H, W, 3) uint8 pixels as a PNG, under a temporary name then renamed.
    zlib level 1: a 1280x720 frame's preview in a third of the default level's
    time (0.055 s against 0.16 s, the file 30% larger): it is written every frame.
    Each row filtered by its left neighbour alone (libpng's SUB filter, 16), not
    by whichever of five filters packs it best: 41 against 81 ms, the file 6%
    larger (a forest frame, 822 against 774 KB); the same pixels."""
    import OpenImageIO as oiio

    pixels = np.ascontiguousarray(pixels, np.uint8)
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], oiio.UINT8)
    spec.attribute("png:compressionLevel", 1)
    spec.attribute("png:filter", 16)
    return _write_image(Path(path), spec, pixels)


def texture_key(path) -> tuple:
    """What identifies a file as written: (absolute path, mtime in ns, size)."""
    st = os.stat(path)
    return (os.path.abspath(path), st.st_mtime_ns, st.st_size)


def read_texture(path) -> np.ndarray:
    """A Sylva texture file as (H, W, C) float32: C = 5 (R G B A Z) or 1 (A)."""
    pixels, names, _ = read_exr_pixels(path)
    data = rgbaz(pixels, names)
    if data is None and "A" in names:
        data = pixels[:, :, names.index("A")][..., None]
    elif data is None:
        raise InputError(f"{path}: a Sylva texture needs channels R G B A Z or A")
    return np.ascontiguousarray(data, np.float32)


class TextureCache:
    """Texture files read for a job, kept up to `budget` bytes (the least recently
    used go first), keyed by the file as written (texture_key), so a rewritten
    file is read again. Owned by whoever renders many frames (a delegate's
    per-shot cache), not by the process."""

    BUDGET = 256 * 2 ** 20        # a few frames' view atlases

    def __init__(self, budget: int = BUDGET):
        self.budget, self._items = int(budget), {}

    def get(self, path) -> np.ndarray:
        key = texture_key(path)
        if key in self._items:
            self._items[key] = self._items.pop(key)      # most recently used last
            return self._items[key]
        data = read_texture(path)
        while self._items and sum(v.nbytes for v in self._items.values()) + data.nbytes > self.budget:
            self._items.pop(next(iter(self._items)))
        self._items[key] = data
        return data
