"""The house layout: the import graph of sylva (every import, at module level or
inside a function, read with ast) has no cycles, and no module imports another
module's private (underscore) names."""
import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {"sylva": REPO / "pipeline", "sylva.plugins": REPO / "plugins", "sylva.schemas": REPO / "schemas"}


def _modules():
    out = {}
    for pkg, root in PACKAGES.items():
        for f in root.rglob("*.py"):
            if "__pycache__" in f.parts:
                continue
            rel = f.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = f
    return out


def _imports(name, path, modules):
    """(imported module, [imported names]) for each import in the file."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                mod = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [a.name for a in node.names]
            sub = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in modules]
            if sub:                      # `from . import x`: x is a module
                for s in sub:
                    yield s, []
                rest = [n for n in names if f"{mod}.{n}" not in modules]
                if rest:
                    yield mod, rest
            else:
                yield mod, names


def _owner(mod, modules):
    while mod and mod not in modules:
        mod = mod.rpartition(".")[0]
    return mod


def _graph():
    modules = _modules()
    edges, private = {m: set() for m in modules}, []
    for name, path in modules.items():
        for mod, names in _imports(name, path, modules):
            target = _owner(mod, modules)
            if not target or target == name:
                continue
            if not (target == "sylva" or name.startswith(target + ".")):   # a package's own __init__ re-exports
                edges[name].add(target)
            for n in names:
                if n.startswith("_") and not n.startswith("__") and target != name:
                    private.append(f"{name} imports {target}.{n}")
    return edges, private


def test_no_import_cycles():
    edges, _ = _graph()
    cycles, state = [], {}

    def visit(n, stack):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                cycles.append(" -> ".join(stack[stack.index(m):] + [m]))
            elif not state.get(m):
                visit(m, stack)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if not state.get(n):
            visit(n, [])
    assert not cycles, "\n".join(cycles)


def test_no_module_imports_anothers_private_names():
    _, private = _graph()
    assert not private, "\n".join(private)


def test_the_graph_sees_imports_inside_functions():
    # guard the guard: a function-level import (the impostor session -> shot) is an edge
    edges, _ = _graph()
    assert "sylva.plugins.impostor.shot" in edges["sylva.plugins.impostor.session"] and "sylva.kernels.volume" in edges["sylva.render.volume"]


def _readme_layout() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```", 2)[1]


def test_readme_layout_names_every_package_folder():
    named, top = set(), None
    for line in _readme_layout().splitlines():
        if m := re.match(r"^([a-z_.]+)/\s", line):
            top = m.group(1)
        elif (m := re.match(r"^  ([a-z_]+)/\s", line)) and top in ("pipeline", "plugins"):
            named.add(f"{top}/{m.group(1)}")
    folders = {f"{top}/{p.name}" for top in ("pipeline", "plugins") for p in (REPO / top).iterdir()
               if p.is_dir() and (p / "__init__.py").is_file()}
    assert not folders - named, f"package folders the README's layout does not name: {sorted(folders - named)}"
    assert not named - folders, f"the README's layout names folders that are not there: {sorted(named - folders)}"


def test_pyproject_lists_every_package_folder():
    """A package folder pyproject.toml does not list is left out of a real
    (non-editable) install: the list must be the folders, no more, no less."""
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join([pkg, *f.parent.relative_to(root).parts]) for pkg, root in PACKAGES.items()
             for f in root.rglob("__init__.py") if "__pycache__" not in f.parts}
    assert listed == found, f"pyproject lacks {sorted(found - listed)}; lists missing {sorted(listed - found)}"
