"""The schema plugin: generated files match their source, every property is
documented, and USD sees the schemas through `import sylva` or
PXR_PLUGINPATH_NAME alone."""
import filecmp
import json
import os
import shutil
import subprocess
import sys
import textwrap

from pxr import Sdf

import sylva.schemas
from conftest import REPO

SCHEMAS = REPO / "schemas"
API_SCHEMAS = ["SylvaVolumeTreeAPI", "SylvaBakeCacheAPI", "SylvaForestAPI", "SylvaBillboardAPI",
               "SylvaShadowCardAPI"]


def test_generated_files_match_schema_source(tmp_path):
    for name in ("schema.usda", "plugInfo.json"):
        shutil.copy(SCHEMAS / name, tmp_path / name)
    proc = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", "schema.usda", "."],
                          cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for name in ("generatedSchema.usda", "plugInfo.json"):
        assert filecmp.cmp(tmp_path / name, SCHEMAS / name, shallow=False), (
            f"schemas/{name} differs from what usdGenSchema makes of schema.usda: run `make schemas`")
    assert "DO NOT EDIT" in (SCHEMAS / "generatedSchema.usda").read_text()


def test_every_class_and_property_has_doc():
    layer = Sdf.Layer.FindOrOpen(str(SCHEMAS / "schema.usda"))
    classes = [p for p in layer.rootPrims if p.name != "GLOBAL"]
    assert {c.name for c in classes} >= set(API_SCHEMAS) | {"SylvaTextureAsset"}
    for cls in classes:
        assert cls.documentation.strip(), f"{cls.name} has no doc"
        for prop in cls.properties:
            assert prop.documentation.strip(), f"{cls.name}.{prop.name} has no doc"


def test_plugin_path_needs_no_pxr():
    code = textwrap.dedent("""
        import sys
        sys.modules['pxr'] = None   # any pxr import now fails
        import sylva.schemas
        print(sylva.schemas.plugin_path())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == sylva.schemas.plugin_path()
    assert os.path.isfile(os.path.join(out.stdout.strip(), "plugInfo.json"))


PROBE = textwrap.dedent("""
    import json, sys
    {prelude}
    from pxr import Usd, UsdVol, UsdGeom, Plug
    stage = Usd.Stage.CreateInMemory()
    asset = stage.DefinePrim('/Tree/density', 'SylvaTextureAsset')
    report = {{
        'asset_is_field': bool(asset.IsA(UsdVol.VolumeFieldAsset)),
        'asset_props': sorted(a.GetName() for a in asset.GetAttributes()),
        'plugin_loaded': bool(Plug.Registry().GetPluginWithName('sylva')),
        'apis': {{}},
    }}
    hosts = {{'SylvaVolumeTreeAPI': 'Volume', 'SylvaForestAPI': 'PointInstancer',
              'SylvaBillboardAPI': 'Mesh', 'SylvaShadowCardAPI': 'Mesh', 'SylvaBakeCacheAPI': 'Xform'}}
    for i, (api, host) in enumerate(sorted(hosts.items())):
        prim = stage.DefinePrim(f'/P{{i}}', host)
        ok = prim.ApplyAPI(api)
        report['apis'][api] = [ok, prim.HasAPI(api),
                               sorted(p for p in prim.GetPropertyNames() if p.startswith('sylva:'))]
    print(json.dumps(report))
""")


def _probe(prelude, env=None):
    full = dict(os.environ)
    full.pop("PXR_PLUGINPATH_NAME", None)
    full.update(env or {})
    out = subprocess.run([sys.executable, "-c", PROBE.format(prelude=prelude)], env=full,
                         capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_import_sylva_registers_every_schema():
    report = _probe("import sylva")
    assert report["plugin_loaded"] and report["asset_is_field"]
    assert {"filePath", "fieldName", "format", "densityScale"} <= set(report["asset_props"])
    for api, (applied, has, props) in report["apis"].items():
        assert applied and has, api
        assert props, f"{api} brought no sylva: properties"
    assert "sylva:gamma" in report["apis"]["SylvaVolumeTreeAPI"][2]
    assert "sylva:bake:contentHash" in report["apis"]["SylvaBakeCacheAPI"][2]


def test_plugin_path_alone_gives_the_same_schemas():
    via_import = _probe("import sylva")
    via_env = _probe("", {"PXR_PLUGINPATH_NAME": sylva.schemas.plugin_path()})
    assert via_env == via_import


def test_without_sylva_the_asset_falls_back_to_xform(tmp_path):
    from pxr import Usd

    path = tmp_path / "fallback.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.DefinePrim("/F", "SylvaTextureAsset").GetAttribute("filePath").Set("tree.vti")
    stage.WriteFallbackPrimTypes()
    stage.Save()
    code = ("from pxr import Usd; s = Usd.Stage.Open(%r); p = s.GetPrimAtPath('/F'); "
            "print(p.GetPrimTypeInfo().GetSchemaType().typeName)" % str(path))
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "UsdGeomXform"


def test_generated_plug_info_is_resource_plugin_named_sylva():
    text = (SCHEMAS / "plugInfo.json").read_text()
    body = json.loads("\n".join(l for l in text.splitlines() if not l.lstrip().startswith("#")))
    plugin = body["Plugins"][0]
    assert plugin["Name"] == "sylva" and plugin["Type"] == "resource"
    assert plugin["ResourcePath"] == "." and "@" not in plugin["Root"]
    assert set(plugin["Info"]["Types"]) == set(API_SCHEMAS) | {"SylvaTextureAsset"}
