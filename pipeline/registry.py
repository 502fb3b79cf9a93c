"""The plugin registry: Sylva plugins are declared as data, found by Plug.

A plugin is a Python module listed in a plugInfo.json as a Plug plugin of
``"Type": "python"``; its ``Info`` holds a ``SylvaPlugins`` list::

    {"Plugins": [{"Type": "python", "Name": "studio_stage", "Root": ".",
                  "Info": {"SylvaPlugins": [{"name": "denoise", "kind": "stage",
                                             "doc": "Denoise the frame's AOVs."}]}}]}

Each kind has a function contract, checked when the module is first loaded:

==========  ==============================================  ======================
kind        contract                                        used by
==========  ==============================================  ======================
stage       ``run(context, task) -> outputs``               bake, emit, ...
delegate    ``open(job) -> session`` (delegate.py), or      ``sylva render --method``
            ``render(scene, settings, progress) -> aovs``
validator   ``validate(stage) -> list[Problem]``            ``sylva validate``
==========  ==============================================  ======================

Discovery order: folders on ``PXR_PLUGINPATH_NAME`` (read by Plug itself),
then Sylva's built-in plugins. A name declared twice keeps the first. Modules
are imported only when looked up; an unknown name fails with the known ones.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass

from sylva.errors import InputError

CONTRACTS = {"stage": ("run",), "delegate": ("open", "render"), "validator": ("validate",)}


@dataclass(frozen=True)
class PluginInfo:
    name: str
    kind: str
    module: str
    doc: str
    path: str
    builtin: bool


def _plug_plugins():
    from pxr import Plug

    import sylva  # noqa: F401  (registers the built-in plugInfo folders)

    return Plug.Registry().GetAllPlugins()


def discover() -> dict[str, PluginInfo]:
    """Every declared Sylva plugin by name, in discovery order."""
    from sylva import builtin_plugin_paths

    builtin_roots = {p.rstrip("/") for p in builtin_plugin_paths()}
    found: dict[str, PluginInfo] = {}
    plugins = sorted(_plug_plugins(), key=lambda p: p.path.rstrip("/") in builtin_roots)
    for plug in plugins:
        entries = plug.metadata.get("SylvaPlugins")
        if not entries:
            continue
        if isinstance(entries, dict):
            entries = [entries]
        for entry in entries:
            name, kind = entry.get("name"), entry.get("kind")
            if not name or kind not in CONTRACTS:
                raise InputError(
                    f"{plug.path}/plugInfo.json: Sylva plugin entry {entry!r} needs a name "
                    f"and a kind of {', '.join(CONTRACTS)}")
            found.setdefault(name, PluginInfo(
                name=name, kind=kind, module=entry.get("module", plug.name),
                doc=entry.get("doc", ""), path=plug.path,
                builtin=plug.path.rstrip("/") in builtin_roots))
    return found


def names(kind: str | None = None) -> list[str]:
    return sorted(n for n, p in discover().items() if kind is None or p.kind == kind)


def load(name: str, kind: str | None = None):
    """Import and return the module of plugin `name` (of `kind`, if given)."""
    plugins = discover()
    info = plugins.get(name)
    if info is None or (kind is not None and info.kind != kind):
        known = ", ".join(names(kind)) or "none"
        what = f"{kind} plugin" if kind else "plugin"
        raise InputError(f"unknown {what} {name!r}; known: {known}")
    if not info.builtin and info.path not in sys.path:
        # a studio plugin's module lives beside its plugInfo.json
        sys.path.insert(0, info.path)
    try:
        module = importlib.import_module(info.module)
    except ImportError as exc:
        raise InputError(f"plugin {name!r}: cannot import module {info.module!r} "
                         f"declared in {info.path}/plugInfo.json: {exc}") from exc
    entries = CONTRACTS[info.kind]
    if not any(callable(getattr(module, e, None)) for e in entries):
        raise InputError(f"plugin {name!r} ({info.module}) is a {info.kind} but has no "
                         f"function {'() or '.join(entries)}()")
    return module


def delegate(name: str):
    """The delegate plugin `name` as the jobs use it (delegate.Delegate: its settings, check, open)."""
    from sylva import delegate as contract

    return contract.Delegate(name, load(name, "delegate"))


def describe() -> str:
    """The registry as a table, for `sylva plugins`."""
    rows = [("NAME", "KIND", "MODULE", "FROM", "DOC")]
    for name, p in discover().items():
        rows.append((name, p.kind, p.module, "built-in" if p.builtin else p.path,
                     p.doc.split("\n")[0]))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4]
                     for r in rows)
