"""A render session's cache (the delegate contract, sylva/delegate.py): typed
entries under one memory budget.

What a delegate keeps from frame to frame (the volume's light, the impostor's
shadow maps, packed tiles and ground sky maps) lives in a `Cache`, not in a
dict of prefixed keys. An entry has a kind (a name: "light", "shadow-map"), a
key within its kind, and its bytes. Each kind keeps its last `keep` entries
(a new key pushes the oldest out: one forest's light at a time, the last four
shadow maps); a child cache (`cache.child("sun 2")`: the light of a second
sun, the near trees' volume pass) is a cache of its own kinds that counts
against the same budget.

The budget bounds what stays between frames and jobs (a preview server or a
farm worker keeps one cache across many jobs): `fit()`, which the session
calls after each frame, measures every entry (the arrays it holds, each
buffer counted once however many entries share it: light grows as frames
light more trees) and drops the least recently used ones until the whole is
within the budget. Entries the frame just used are dropped last; when even
they are over the budget they are dropped too, with a note (the next frame
makes them again: slower, the same pixels).

The budget: `sylva render --cache-mb N`, else the environment's
SYLVA_CACHE_MB, else half of the memory available when the cache is made.
"""
from __future__ import annotations

import dataclasses
import itertools
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from sylva.errors import InputError

ENV = "SYLVA_CACHE_MB"
_ANY = object()


def budget_of(mb=None, where: str = "--cache-mb") -> int:
    """The budget in bytes: mb (megabytes) if given, else $SYLVA_CACHE_MB, else
    half of the memory available now."""
    if mb is None and os.environ.get(ENV):
        mb, where = os.environ[ENV], ENV
    if mb is None:
        from sylva.io import files

        return files.available_memory() // 2
    try:
        value = float(mb)
    except (TypeError, ValueError):
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise InputError(f"{where} {mb!r}: megabytes the render may keep between frames, a number above 0")
    return int(value * 1024 * 1024)


def _arrays(value, seen: set, out: dict) -> None:
    """Every numpy buffer `value` holds (walking containers, dataclasses and
    objects' attributes), by the id of the memory it owns."""
    if id(value) in seen or value is None or isinstance(value, (str, bytes, int, float, bool, Path)):
        return
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        base = value
        while isinstance(base.base, np.ndarray):
            base = base.base
        out[id(base)] = base.nbytes
        return
    if isinstance(value, dict):
        items = itertools.chain(value.keys(), value.values())
    elif isinstance(value, (list, tuple, set, frozenset)):
        items = value
    elif isinstance(value, Cache):
        return                      # a child cache is measured as itself
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        items = (getattr(value, f.name, None) for f in dataclasses.fields(value))
    elif hasattr(value, "__dict__") and not isinstance(value, type):
        items = vars(value).values()
    elif hasattr(value, "__slots__"):
        items = (getattr(value, n, None) for n in value.__slots__)
    else:
        return
    for item in items:
        _arrays(item, seen, out)


def nbytes(value) -> int:
    """The bytes of the numpy arrays a value holds, each buffer once."""
    out: dict = {}
    _arrays(value, set(), out)
    return int(sum(out.values()))


@dataclasses.dataclass
class Entry:
    kind: str
    key: object
    value: object
    used: int                 # the tick it was last put or got
    nbytes: int = 0
    pinned: bool = False      # the only copy of what it holds: never dropped for the budget


class Cache:
    """Kinds of entries, each keeping its last `keep` keys, and child caches,
    all within one memory budget (bytes)."""

    def __init__(self, budget: int | None = None, folder: Path | None = None, *, name: str = "",
                 _root: Cache | None = None):
        self.name = name
        self.folder = folder          # where a delegate may keep what outlives the process (the bake folder)
        self._root = _root or self
        self._kinds: dict[str, OrderedDict] = {}
        self._keep: dict[str, int] = {}
        self._children: dict[str, Cache] = {}
        if _root is None:
            self.budget = budget_of() if budget is None else int(budget)
            self._tick = 0
            self._frame_tick = 0
            self.notes: list[str] = []
            self._noted: set = set()

    @classmethod
    def unbounded(cls) -> Cache:
        """A cache for one call alone (a render without a job's cache): no budget to keep to."""
        return cls(budget=1 << 62)

    # ------------------------------------------------------------ entries

    def _next(self) -> int:
        root = self._root
        root._tick += 1
        return root._tick

    def get(self, kind: str, key=None, default=None):
        """The value kept for (kind, key), else default."""
        entries = self._kinds.get(kind)
        entry = entries.get(key) if entries is not None else None
        if entry is None:
            return default
        entry.used = self._next()
        entries.move_to_end(key)
        return entry.value

    def put(self, kind: str, value, key=None, keep: int = 1, pinned: bool = False):
        """Keep value as (kind, key); the kind keeps its last `keep` keys. Returns value.
        pinned: the value is the only copy of what it holds (nothing the session
        has could make it again: the blend mode's tiles, taken over from the
        bakes), so the budget never drops it; it counts against the budget."""
        if keep < 1:
            raise ValueError(f"cache kind {kind!r}: keep {keep}, at least 1")
        entries = self._kinds.setdefault(kind, OrderedDict())
        self._keep[kind] = keep
        entries.pop(key, None)
        entries[key] = Entry(kind, key, value, self._next(), pinned=pinned)
        while len(entries) > keep:
            entries.popitem(last=False)
        return value

    def drop(self, kind: str, key=_ANY) -> None:
        """Drop one entry of a kind, or (no key) all of them."""
        entries = self._kinds.get(kind)
        if entries is None:
            return
        if key is _ANY:
            entries.clear()
        else:
            entries.pop(key, None)

    def values(self, kind: str) -> list:
        """The values kept of a kind, oldest first."""
        return [e.value for e in self._kinds.get(kind, {}).values()]

    def child(self, name: str) -> Cache:
        """A cache of its own kinds under this one, within the same budget (the
        folder is this one's)."""
        c = self._children.get(name)
        if c is None:
            c = self._children[name] = Cache(folder=self.folder, name=f"{self.name}/{name}".lstrip("/"),
                                             _root=self._root)
        return c

    # ------------------------------------------------------------ the budget

    def _entries(self):
        for entries in self._kinds.values():
            yield from entries.values()
        for c in self._children.values():
            yield from c._entries()

    def _owner(self, entry: Entry) -> Cache:
        if entry.key in self._kinds.get(entry.kind, ()) and self._kinds[entry.kind][entry.key] is entry:
            return self
        for c in self._children.values():
            found = c._owner(entry)
            if found is not None:
                return found
        return None

    def measure(self) -> int:
        """Every entry's bytes (buffers shared between entries count for the one
        used last); the whole."""
        seen, total = set(), 0
        for entry in sorted(self._entries(), key=lambda e: -e.used):
            out: dict = {}
            _arrays(entry.value, set(), out)
            entry.nbytes = int(sum(b for k, b in out.items() if k not in seen))
            seen.update(out)
            total += entry.nbytes
        return total

    def fit(self) -> int:
        """Drop the least recently used entries until the whole is within the
        budget (entries of the frame since the last fit last, with a note).
        Returns the bytes kept."""
        root = self._root
        total = root.measure()
        if total > root.budget:
            for entry in sorted(root._entries(), key=lambda e: e.used):
                if total <= root.budget:
                    break
                if entry.pinned:
                    if entry.kind not in root._noted:
                        root._noted.add(entry.kind)
                        root.notes.append(
                            f"cache: the {entry.kind} ({entry.nbytes / 2**20:.0f} MB) is over the render's memory "
                            f"budget ({root.budget / 2**20:.0f} MB, --cache-mb or {ENV}) but is kept: it is the "
                            "only copy of what it holds")
                    continue
                if entry.used > root._frame_tick and entry.kind not in root._noted:
                    root._noted.add(entry.kind)
                    root.notes.append(
                        f"cache: the {entry.kind} ({entry.nbytes / 2**20:.0f} MB) does not fit the render's "
                        f"memory budget ({root.budget / 2**20:.0f} MB, --cache-mb or {ENV}) with what the frame "
                        "needs besides: it is made again when a frame needs it")
                owner = root._owner(entry)
                if owner is not None:
                    owner._kinds[entry.kind].pop(entry.key, None)
                total -= entry.nbytes
            total = root.measure()      # what is kept, as measured (not as reckoned)
        root._frame_tick = root._tick
        return total
