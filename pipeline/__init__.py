"""Sylva: volumetric forests in USD pipelines.

Importing ``sylva`` registers the Sylva schema plugin and the built-in Sylva
plugins with USD's Plug registry. It has to happen before anything asks for
``Usd.SchemaRegistry()``: a schema plugin registered after that is silently
ignored, so :func:`ensure_registered` checks and fails loudly instead.
"""
from __future__ import annotations

from pathlib import Path

__version__ = "0.1.0"

_PACKAGE = Path(__file__).resolve().parent
_registered = False


class RegistrationError(RuntimeError):
    """The schema plugin could not be made visible to USD."""


def builtin_plugin_paths() -> list[str]:
    """plugInfo.json folders that ship with Sylva: the schemas, then plugins."""
    from sylva import plugins, schemas

    plugin_root = Path(plugins.__file__).resolve().parent
    found = sorted(str(p.parent) for p in plugin_root.glob("*/plugInfo.json"))
    return [schemas.plugin_path(), *found]


_broken: list = []      # a plug registry that could not be read (a garbage plugInfo.json on the plugin path)


def ensure_registered() -> None:
    """Register the built-in plugInfo folders with Plug, once per process.
    A plugin file USD cannot read (one of another package's, on
    PXR_PLUGINPATH_NAME) is a RegistrationError of one line naming it, raised
    here and by every later call, so the CLI can say it and exit 2."""
    global _registered
    if _registered:
        return
    if _broken:
        raise _broken[0]
    try:
        from pxr import Plug, Tf, Usd
    except ImportError:  # e.g. a launcher that only wants schemas.plugin_path()
        return
    try:
        Plug.Registry().RegisterPlugins(builtin_plugin_paths())
        found = Usd.SchemaRegistry().FindConcretePrimDefinition("SylvaTextureAsset")
    except Tf.ErrorException as exc:
        import re

        text = " ".join(str(exc).split())
        m = re.search(r": '(.*)'$", text)
        _broken.append(RegistrationError(f"USD's plugin registry cannot be read: {m.group(1) if m else text} "
                                         "(check PXR_PLUGINPATH_NAME)"))
        raise _broken[0] from None
    if not found:
        raise RegistrationError(
            "the Sylva schemas are not in USD's schema registry: something used "
            "Usd.SchemaRegistry() before `import sylva`. Import sylva first, or put "
            "sylva.schemas.plugin_path() on PXR_PLUGINPATH_NAME."
        )
    _registered = True


try:
    ensure_registered()
except RegistrationError:
    if not _broken:           # the schemas used before sylva: say so to whoever imports it
        raise
