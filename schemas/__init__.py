"""The Sylva USD schema plugin: schema.usda, generatedSchema.usda, plugInfo.json.

Importable without pxr, so that launchers of other USD applications can find
the folder to put on PXR_PLUGINPATH_NAME::

    export PXR_PLUGINPATH_NAME=$(python -c "import sylva.schemas as s; print(s.plugin_path())")
"""
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def plugin_path() -> str:
    """Folder holding the schema plugin's plugInfo.json."""
    return str(_HERE)


def schema_source() -> Path:
    """The hand-written schema.usda that the generated files come from."""
    return _HERE / "schema.usda"
