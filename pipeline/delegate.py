"""The render delegate contract: what `sylva render --method NAME` asks of a delegate plugin.

A delegate is a module declared in a plugInfo.json (registry.py) with:

``SETTINGS``
    a `Settings`: each setting once, with its name, type (its default's),
    default, domain and doc. A setting may take its default from the forest
    schema (``schema="sylva:forest:lodTarget"``: the value authored on the
    stage's forest, else the schema's fallback) and may be given by a render
    option of its own (``option="--lod-target"``) instead of ``-s``. A
    delegate may name presets (``presets={"draft": {...}}``: ``--quality``).
``open(job) -> session``
    job: a `Job` (the stage, the frames, the checked settings, the folders,
    the cache the caller keeps across jobs). The session renders the job's
    frames one at a time, ``session.render(frame, progress) -> dict``: the
    AOVs (``color`` (H, W, 3), ``alpha``, ``depth``; ``deep`` when the job
    asks), ``stats`` (seconds by name end in ``_seconds``; whole numbers
    are counts), ``notes`` (what it could not render as authored, one line
    each), ``header`` (more EXR header entries) and ``scene`` (the frame's
    scene records, whose camera and settings the header names). ``session.close()``
    when the job ends, however it ends.

and, optionally:

``check(job, scene)``
    more checks of the job against its first frame's scene, before any work
    (an InputError names what is wrong);
``shot_tasks(job) -> [Task]``
    work the shot needs once before any frame (the impostors' bakes), which
    a farm runs as tasks of their own: each a picklable function and its
    arguments, and a key that names its content (clients rendering the same
    shot share the task).

A delegate that only has ``render(scene, settings, progress[, cache, deep])``
(a frame from scene records) is opened with `FrameSession`, which reads each
frame's scene and calls it; its settings may be a plain dict of defaults
(``DEFAULTS``), checked by type. The jobs (render, the farm's chunks, compare,
preview) know delegates only through this module and the registry.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sylva.errors import InputError

KINDS = (bool, int, float, str)


@dataclass(frozen=True)
class Setting:
    """One setting of a delegate. Its type is its default's (bool, int, float or
    str). Numbers: `low` and `high` bound it (`low_open`/`high_open`: the bound
    itself not allowed); ints are whole numbers. Strings: `choices`, when
    given, are the values it takes. `check`: a function of (value, where) that
    returns the value or raises InputError, for a domain the fields above do
    not say (it replaces them; `takes` says that domain in words). `option`: the render option that gives it
    (then -s does not); `schema`: the forest attribute whose authored value,
    else whose schema fallback, is its default."""
    name: str
    default: Any
    doc: str
    choices: tuple = ()
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    option: str | None = None
    schema: str | None = None
    check: Callable | None = None
    takes: str = ""

    @property
    def kind(self) -> type:
        return next(k for k in KINDS if type(self.default) is k)

    def domain(self) -> str:
        """What the setting takes, in words (for messages and `sylva plugins NAME`)."""
        if self.takes:
            return self.takes
        kind = self.kind
        if kind is bool:
            return "true or false"
        if kind is str:
            return f"one of {', '.join(self.choices)}" if self.choices else "a string"
        what = "a whole number" if kind is int else "a finite number"
        low = "" if self.low is None else f" above {self.low:g}" if self.low_open else f" from {self.low:g}"
        high = "" if self.high is None else f" below {self.high:g}" if self.high_open else f" to {self.high:g}"
        return what + low + high

    def value(self, value, where: str):
        """The value checked (ints as int, floats as float); where: what gave it, for the message."""
        if self.check is not None:
            return self.check(value, where)
        kind = self.kind
        bad = InputError(f"{where}={_show(value)}: {self.domain()}")
        if kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise bad
            return bool(value)
        if kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad
            return value
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise bad
        v = float(value)
        if not math.isfinite(v) or (kind is int and v != int(v)):
            raise bad
        if self.low is not None and (v <= self.low if self.low_open else v < self.low):
            raise bad
        if self.high is not None and (v >= self.high if self.high_open else v > self.high):
            raise bad
        return int(v) if kind is int else v


def _show(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{float(value):g}"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    return repr(value) if isinstance(value, str) else str(value)


class Settings:
    """A delegate's settings, declared once: owner names the delegate in messages;
    presets: named sets of values (``--quality``)."""

    def __init__(self, owner: str, settings, presets: dict | None = None):
        self.owner = owner
        self.by_name = {s.name: s for s in settings}
        self.presets = dict(presets or {})
        for name, preset in self.presets.items():
            self.check(preset, where=f"--quality {name}")

    @classmethod
    def of_defaults(cls, owner: str, defaults: dict) -> "Settings":
        """Settings of a plain dict of defaults (a delegate written before `Setting`): each checked by type."""
        return cls(owner, [Setting(k, v, "") for k, v in defaults.items()])

    def __iter__(self):
        return iter(self.by_name.values())

    def __contains__(self, name) -> bool:
        return name in self.by_name

    def __getitem__(self, name) -> Setting:
        return self.by_name[name]

    @property
    def defaults(self) -> dict:
        return {s.name: s.default for s in self}

    def option_of(self, option: str) -> Setting | None:
        return next((s for s in self if s.option == option), None)

    def check(self, given: dict | None, where: str | None = None) -> dict:
        """The settings over the defaults, each given one checked: an unknown name
        or a bad value is an InputError naming it, before any work."""
        given = dict(given or {})
        unknown = sorted(set(given) - set(self.by_name))
        if unknown:
            raise InputError(f"{self.owner} delegate: unknown setting(s) {', '.join(unknown)}; known: "
                             f"{', '.join(self.by_name)}")
        out = self.defaults
        for name, value in given.items():
            out[name] = self.by_name[name].value(value, f"{where or self.owner + ' delegate:'} {name}")
        return out

    def parse(self, pairs) -> dict:
        """-s KEY=VALUE strings as settings: values as JSON literals where they
        parse (1, 0.5, true, "x"), plain strings otherwise; each checked."""
        out = {}
        for pair in pairs or ():
            key, sep, text = str(pair).partition("=")
            key = key.strip()
            if not sep or not key:
                raise InputError(f"-s {pair!r}: give KEY=VALUE, e.g. -s light_step=0.5")
            setting = self.by_name.get(key)
            if setting is None:
                raise InputError(f"-s {key}: not a setting of the {self.owner} delegate; known: "
                                 f"{', '.join(s.name for s in self if s.option is None)}")
            if setting.option is not None:
                raise InputError(f"-s {key}: use {setting.option}")
            try:
                value = json.loads(text)
            except ValueError:
                value = text
            out[key] = setting.value(value, f"-s {key}")
        return out

    def resolve(self, pairs=(), quality: str | None = None, options: dict | None = None,
                forest: dict | None = None, values: dict | None = None) -> dict:
        """A job's settings, each from the first that gives it: its render option
        (options: {option: value or None}), values (settings by name, from a
        program), -s (pairs), the --quality preset, the forest's authored
        attribute (forest: sylva:forest:* by short name), the schema's fallback,
        the default. Every value checked, naming where it came from."""
        explicit = self.parse(pairs)
        for name, value in (values or {}).items():
            if name not in self.by_name:
                raise InputError(f"{self.owner} delegate: unknown setting {name}; known: {', '.join(self.by_name)}")
            explicit[name] = self.by_name[name].value(value, f"{self.owner} delegate: {name}")
        out = self.defaults
        for s in self:
            if s.schema is not None:
                fallback = schema_fallback(s.schema)
                if fallback is not None:
                    out[s.name] = s.value(fallback, f"{s.schema} (schema fallback)")
                authored = (forest or {}).get(s.schema.rsplit(":", 1)[-1])
                if authored is not None:
                    out[s.name] = s.value(authored, s.schema)
        if quality is not None:
            if not self.presets:
                raise InputError(f"--quality {quality}: the {self.owner} method has no quality presets")
            if quality not in self.presets:
                raise InputError(f"--quality {quality}: not a preset of the {self.owner} method; known: "
                                 f"{', '.join(self.presets)}")
            out.update(self.presets[quality])
        out.update(explicit)
        for option, value in (options or {}).items():
            if value is None:
                continue
            setting = self.option_of(option)
            if setting is None:
                raise InputError(f"{option} {_show(value)}: not an option of the {self.owner} method")
            out[setting.name] = setting.value(value, option)
        return out

    def table(self) -> str:
        """The settings as a text table (`sylva plugins NAME`)."""
        rows = [("SETTING", "DEFAULT", "TAKES", "DOC")]
        for s in self:
            default = _show(s.default) + (f" ({s.schema})" if s.schema else "")
            rows.append((s.name + (f" ({s.option})" if s.option else ""), default, s.domain(), s.doc))
        widths = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r[:3], widths)) + "  " + r[3] for r in rows]
        for name, preset in self.presets.items():
            lines.append(f"--quality {name}: " + (", ".join(f"{k}={_show(v)}" for k, v in preset.items()) or
                                                   "the defaults"))
        return "\n".join(lines)


_FALLBACKS: dict = {}


def schema_fallback(attribute: str):
    """The fallback the Sylva schemas give an API attribute (None: no such attribute)."""
    if attribute not in _FALLBACKS:
        from pxr import Usd

        import sylva

        sylva.ensure_registered()
        value = None
        registry = Usd.SchemaRegistry()
        for api in ("SylvaForestAPI",):
            definition = registry.FindAppliedAPIPrimDefinition(api)
            prop = definition.GetAttributeDefinition(attribute) if definition else None
            if prop:
                value = prop.GetFallbackValue()
                break
        _FALLBACKS[attribute] = value
    value = _FALLBACKS[attribute]
    return str(value) if value is not None and not isinstance(value, (bool, int, float, str)) else value


@dataclass
class Job:
    """What a delegate session is opened with.

    method: the delegate's registered name; stage_path and stage (open,
    composed); frames: the frames this job renders, in order; camera,
    resolution, render_settings: as `sylva render` takes them (None: the
    stage's); settings: resolved and checked (Settings.resolve); out_dir:
    the folder of the job's first product (bakes and emits go beside it
    unless bake_dir / emit_dir say); write_emit: also write what `sylva emit`
    writes; deep: deep samples a pixel (0: none); cache: a sylva.cache.Cache,
    what the session keeps between frames under the render's memory budget
    (a farm worker keeps one across its chunks; the render job fits it to
    the budget after each frame); say: one line for the user (stderr)."""
    method: str
    stage_path: str
    stage: Any
    frames: list
    settings: dict
    out_dir: Path
    camera: str | None = None
    resolution: tuple | None = None
    render_settings: str | None = None
    bake_dir: Path | None = None
    emit_dir: Path | None = None
    write_emit: bool = False
    deep: int = 0
    quiet: bool = False
    cache: Any = field(default_factory=lambda: _new_cache())
    say: Callable = print

    def read_scene(self, frame: float):
        """The frame's scene records (scene_index.read_scene) of the job's stage, camera and settings."""
        from sylva.scene import scene_index

        return scene_index.read_scene(self.stage, frame, camera=self.camera, resolution=self.resolution,
                                      settings=self.render_settings)


def _new_cache():
    from sylva.cache import Cache

    return Cache()


@dataclass(frozen=True)
class Task:
    """Work a shot needs once before its frames (delegate.shot_tasks): fn(*args) -> a line to say."""
    key: str
    fn: Callable
    args: tuple


class FrameSession:
    """The session of a delegate that renders a frame from scene records
    (``render(scene, settings, progress[, cache, deep])``): each frame's scene
    read from the job's stage, the job's cache handed on when the function
    takes one (the volume's light, kept across frames)."""

    def __init__(self, render: Callable, job: Job):
        import inspect

        self._render, self.job = render, job
        params = inspect.signature(render).parameters
        self._takes_cache, self._takes_deep = "cache" in params, "deep" in params
        if job.deep and not self._takes_deep:
            raise InputError(f"--deep: the {job.method} delegate makes no deep samples")

    def render(self, frame: float, progress=None) -> dict:
        import time

        t0 = time.perf_counter()
        scene = self.job.read_scene(frame)
        scene_seconds = time.perf_counter() - t0
        kw = {}
        if self._takes_cache:
            kw["cache"] = self.job.cache
        if self.job.deep:
            kw["deep"] = self.job.deep
        aovs = dict(self._render(scene, dict(self.job.settings), progress, **kw))
        aovs["stats"] = {"scene_seconds": scene_seconds, **aovs.get("stats", {})}
        aovs["notes"] = tuple(scene.notes) + tuple(aovs.get("notes", ()))
        aovs.setdefault("header", {})
        aovs["scene"] = scene
        return aovs

    def close(self) -> None:
        pass


class Delegate:
    """A loaded delegate plugin as the jobs use it: name, settings, check, open, shot_tasks."""

    def __init__(self, name: str, module):
        self.name, self.module = name, module
        declared = getattr(module, "SETTINGS", None)
        if isinstance(declared, Settings):
            self.settings = declared
        else:
            defaults = declared if isinstance(declared, dict) else getattr(module, "DEFAULTS", None) or {}
            self.settings = Settings.of_defaults(name, defaults)

    def check(self, job: Job, scene) -> None:
        fn = getattr(self.module, "check", None)
        if fn is not None:
            fn(job, scene)

    def open(self, job: Job):
        fn = getattr(self.module, "open", None)
        if fn is not None:
            return fn(job)
        return FrameSession(self.module.render, job)

    def shot_tasks(self, job: Job) -> list:
        fn = getattr(self.module, "shot_tasks", None)
        return list(fn(job)) if fn is not None else []
