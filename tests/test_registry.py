"""Plugins are data: declared in plugInfo.json, found by Plug, imported lazily."""
import json
import textwrap

import pytest

from sylva import registry
from sylva.errors import InputError
from conftest import run_sylva


def test_builtin_validator_is_declared_and_loads():
    plugins = registry.discover()
    assert plugins["sylva-stage"].kind == "validator" and plugins["sylva-stage"].builtin
    module = registry.load("sylva-stage", "validator")
    assert callable(module.validate)


def test_unknown_name_lists_known_ones():
    with pytest.raises(InputError) as err:
        registry.load("no-such-delegate", "delegate")
    assert "no-such-delegate" in str(err.value) and "known:" in str(err.value)
    with pytest.raises(InputError) as err:
        registry.load("no-such-plugin")
    assert "sylva-stage" in str(err.value)


def _studio_plugin(root, module_body, kind="stage", name="studio-denoise"):
    folder = root / "studio_denoise"
    folder.mkdir(parents=True)
    (folder / "plugInfo.json").write_text(json.dumps({"Plugins": [{
        "Type": "python", "Name": "studio_denoise", "Root": ".",
        "Info": {"SylvaPlugins": [{"name": name, "kind": kind, "doc": "A studio's own stage."}]}}]}))
    (folder / "studio_denoise.py").write_text(textwrap.dedent(module_body))
    return folder


def test_studio_plugin_on_pxr_pluginpath_is_found(tmp_path):
    folder = _studio_plugin(tmp_path, """
        LOADED = True
        def run(context, task):
            return {"denoised": task}
    """)
    proc = run_sylva("plugins", env={"PXR_PLUGINPATH_NAME": str(folder)}, check=0)
    line = next(l for l in proc.stdout.splitlines() if l.startswith("studio-denoise"))
    assert "stage" in line and str(folder) in line
    code = ("import sylva.registry as r; m = r.load('studio-denoise', 'stage'); "
            "print(m.run(None, 7))")
    import subprocess, sys, os
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PXR_PLUGINPATH_NAME": str(folder)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "{'denoised': 7}"


def test_plugin_modules_are_imported_only_when_looked_up(tmp_path):
    folder = _studio_plugin(tmp_path, "raise SystemExit('imported too early')\n")
    # listing reads metadata only: a module that dies on import does not matter
    proc = run_sylva("plugins", env={"PXR_PLUGINPATH_NAME": str(folder)}, check=0)
    assert "studio-denoise" in proc.stdout


def test_plugin_without_its_contract_function_is_rejected(tmp_path):
    folder = _studio_plugin(tmp_path, "def not_run():\n    pass\n", kind="delegate", name="bad-delegate")
    import subprocess, sys, os
    code = "import sylva.registry as r; r.load('bad-delegate')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PXR_PLUGINPATH_NAME": str(folder)})
    assert out.returncode != 0 and "has no function open() or render()" in out.stderr
