"""Frame specs (usdrecord's grammar) and output file patterns."""
from __future__ import annotations

import re

from .errors import InputError

_PATTERN = re.compile(r"#+|\$F(\d*)")


def parse_frames(spec: str) -> list[float]:
    """Frames of a spec like '1:120', '101:148x2,150' or '7', in order, unique.

    Each comma-separated part is parsed by UsdUtils.TimeCodeRange.
    """
    from pxr import Tf, UsdUtils

    if spec is None or not str(spec).strip():
        raise InputError("empty frame spec; use e.g. 1:120, 101:148x2,150 or 7")
    frames: list[float] = []
    for part in str(spec).split(","):
        part = part.strip()
        try:
            rng = UsdUtils.TimeCodeRange.CreateFromFrameSpec(part)
        except Tf.ErrorException:
            rng = None
        if not part or rng is None or not rng.IsValid():
            raise InputError(f"bad frame spec {spec!r}: cannot parse {part!r}; "
                             "use START:END[xSTRIDE], comma-separated, e.g. 101:148x2,150")
        for t in rng:
            v = float(t.GetValue())
            if v not in frames:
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
