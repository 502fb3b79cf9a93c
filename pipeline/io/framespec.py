"""Frame specs (usdrecord's grammar) and output file patterns."""
from __future__ import annotations

import math
import re

from sylva.errors import InputError

_PATTERN = re.compile(r"#+|\$F(\d*)")


MAX_FRAMES = 100_000     # a shot of more frames is almost surely a typo (1:100000000)


def parse_frames(spec: str) -> list[float]:
    """Frames of a spec like '1:120', '101:148x2,150' or '7', in order, unique.

    Each comma-separated part is parsed by UsdUtils.TimeCodeRange; more than
    MAX_FRAMES frames in all is an error (counted before any is listed)."""
    from pxr import Tf, UsdUtils

    if spec is None or not str(spec).strip():
        raise InputError(f"--frames {spec!r}: empty frame spec; use e.g. 1:120, 101:148x2,150 or 7")
    ranges, total = [], 0
    for part in str(spec).split(","):
        part = part.strip()
        try:
            rng = UsdUtils.TimeCodeRange.CreateFromFrameSpec(part)
        except Tf.ErrorException:
            rng = None
        if not part or rng is None or not rng.IsValid():
            raise InputError(f"--frames {spec!r}: bad frame spec: cannot parse {part!r}; "
                             "use START:END[xSTRIDE], comma-separated, e.g. 101:148x2,150")
        start, end, stride = (float(rng.startTimeCode.GetValue()), float(rng.endTimeCode.GetValue()),
                              float(rng.stride))
        if not all(math.isfinite(v) for v in (start, end, stride)):
            raise InputError(f"--frames {spec!r}: {part!r} is not finite")
        total += int(math.floor((end - start) / stride + 1e-9)) + 1 if stride else 1
        if total > MAX_FRAMES:
            raise InputError(f"--frames {spec!r}: more than {MAX_FRAMES:,} frames")
        ranges.append(rng)
    frames: list[float] = []
    seen: set = set()
    for rng in ranges:
        for t in rng:
            v = float(t.GetValue())
            if v not in seen:
                seen.add(v)
                frames.append(v)
    return frames


def has_frame_token(pattern: str) -> bool:
    return bool(_PATTERN.search(pattern))


def expand(pattern: str, frame: float) -> str:
    """Put the frame into '####' (padded to the count of #) or '$F4' / '$F'."""

    def fmt(width: int) -> str:
        if float(frame).is_integer():
            return f"{int(frame):0{width}d}"
        whole, frac = f"{frame:.3f}".rstrip("0").split(".")
        return f"{int(whole):0{width}d}.{frac}"

    def sub(m: re.Match) -> str:
        tok = m.group(0)
        if tok.startswith("#"):
            return fmt(len(tok))
        return fmt(int(m.group(1)) if m.group(1) else 1)

    return _PATTERN.sub(sub, pattern)
