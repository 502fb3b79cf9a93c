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


def ensure_registered() -> None:
    """Register the built-in plugInfo folders with Plug, once per process."""
    global _registered
    if _registered:
        return
    try:
        from pxr import Plug, Usd
    except ImportError:  # e.g. a launcher that only wants schemas.plugin_path()
        return
    Plug.Registry().RegisterPlugins(builtin_plugin_paths())
    if not Usd.SchemaRegistry().FindConcretePrimDefinition("SylvaTextureAsset"):
        raise RegistrationError(
            "the Sylva schemas are not in USD's schema registry: something used "
            "Usd.SchemaRegistry() before `import sylva`. Import sylva first, or put "
            "sylva.schemas.plugin_path() on PXR_PLUGINPATH_NAME."
        )
    _registered = True


ensure_registered()
