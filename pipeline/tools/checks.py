"""Checks of command-line values, made before any work: each failure is one
InputError (exit 2) naming the option and the value."""
from __future__ import annotations

import math
import re
from pathlib import Path

from sylva.errors import InputError
from sylva.io import files

MAX_SIDE = 32768                  # pixels per side of a frame
FILM_BYTES_PER_PIXEL = 160        # film, AOV planes, EXR and PNG buffers, the kernels' per-pixel arrays
OUTPUT_EXTENSIONS = (".exr",)
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx|inproc)://[^\s/:]+(:\d{1,5})?/?$")


def positive(value, option: str, what: str = "") -> float:
    """A finite value > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{option} {value!r}: not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{option} {value}: must be positive and finite{' (' + what + ')' if what else ''}")
    return v


def resolution(res, option: str = "--res") -> tuple[int, int] | None:
    """W H within MAX_SIDE whose frame fits in the memory available."""
    if res is None:
        return None
    w, h = int(res[0]), int(res[1])
    if w <= 0 or h <= 0:
        raise InputError(f"{option} {w} {h}: must be positive")
    if w > MAX_SIDE or h > MAX_SIDE:
        raise InputError(f"{option} {w} {h}: at most {MAX_SIDE} pixels per side")
    files.check_memory(float(w) * h * FILM_BYTES_PER_PIXEL, f"{option} {w} {h}")
    return w, h


def output_pattern(pattern: str, where: str) -> str:
    """An EXR file pattern: not a folder, an extension Sylva writes."""
    text = str(pattern)
    if text.endswith(("/", "\\")) or Path(text).is_dir():
        raise InputError(f"{where} {text}: is a folder; give a file pattern such as {text.rstrip('/')}/frame.####.exr")
    if Path(text).suffix.lower() not in OUTPUT_EXTENSIONS:
        raise InputError(f"{where} {text}: Sylva writes OpenEXR; end the pattern in .exr "
                         "(a PNG preview is written beside it)")
    return text


def product_name(name: str, prim: str) -> str:
    """A RenderProduct's productName from the stage: absolute, or relative to
    the current folder (as husk resolves it), never with a '..' component, so
    a relative name cannot climb out of the folder the render runs in (-o
    overrides the stage's names and may point anywhere)."""
    if ".." in Path(name).parts:
        raise InputError(f"{prim}.productName: {name!r}: a product name may not contain '..'; give it "
                         "absolute or relative to the current folder, or pass -o")
    return output_pattern(name, f"{prim}.productName")


def folder(path, option: str) -> Path | None:
    """A folder option (--bake-dir, --emit-dir): absent or a folder, and not under a file."""
    if path is None:
        return None
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: is a file, not a folder")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{option} {path}: {parent} is a file, not a folder")
            break
    return path


def scheduler_address(address: str) -> str:
    if not _ADDRESS.match(str(address)):
        raise InputError(f"--scheduler {address!r}: not a scheduler address; use e.g. tcp://HOST:8786")
    port = str(address).rstrip("/").rsplit(":", 1)[-1]
    if port.isdigit() and not 0 < int(port) < 65536:
        raise InputError(f"--scheduler {address!r}: port {port} out of range")
    return str(address)


def chunk(spec) -> int | None:
    """--chunk: a whole number of frames (at least 1), or auto (None)."""
    if spec in (None, "auto"):
        return None
    try:
        size = int(spec)
    except (TypeError, ValueError):
        size = 0
    if size < 1 or str(spec).strip() != str(size):
        raise InputError(f"--chunk {spec}: a whole number of frames (at least 1), or auto")
    return size
