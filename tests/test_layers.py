"""The packages import one way: every import of every module (inside functions too) goes to
its own layer or one below, by the layer table of docs/architecture.md."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {"schema": "zendyn.schema", "actors": "zendyn.actors", "dashboards": "zendyn.dashboards",
           "deploy": "zendyn.deploy"}  # fmt: skip


def _layers() -> dict[str, tuple[int, str]]:
    """Module prefix -> (layer, its name), from the table in docs/architecture.md."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    out = {}
    for number, name, prefixes in re.findall(r"^layer (\d)  (\w+) +(.+)$", text, re.M):
        for prefix in prefixes.split():
            out[prefix] = (int(number), name)
    return out


def _modules() -> dict[str, Path]:
    out = {}
    for folder, package in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = [p for p in path.relative_to(ROOT / folder).with_suffix("").parts
                     if p != "__init__"]  # fmt: skip
            out[".".join([package, *parts])] = path
    return out


def _imports(module: str, path: Path, known: set[str]) -> set[str]:
    """The zendyn modules `module` imports (a name imported from a package, if that name is
    a module, counts as that module)."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, *([base] if base else [])])
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known}
    return {m for m in found if m.startswith("zendyn.")}


def _layer_of(module: str, layers: dict[str, tuple[int, str]]) -> tuple[int, str]:
    prefix = max((p for p in layers if module == p or module.startswith(p + ".")), key=len)
    return layers[prefix]


def test_the_layer_table_covers_every_module_and_names_only_real_ones() -> None:
    layers, modules = _layers(), _modules()
    assert {name for _, name in layers.values()} == {"model", "core", "shells", "around", "cli"}
    assert set(layers) <= set(modules), set(layers) - set(modules)
    for module in modules:
        _layer_of(module, layers)  # raises if no layer starts it


def test_no_module_imports_a_higher_layer() -> None:
    layers, modules = _layers(), _modules()
    wrong = []
    for module, path in sorted(modules.items()):
        mine = _layer_of(module, layers)
        for imported in sorted(_imports(module, path, set(modules))):
            theirs = _layer_of(imported, layers)
            if theirs[0] > mine[0]:
                wrong.append(f"{module} ({mine[1]}) imports {imported} ({theirs[1]})")
    assert not wrong, "\n".join(wrong)


def test_the_model_imports_no_other_zendyn_package() -> None:
    modules = _modules()
    for module, path in modules.items():
        if module.startswith("zendyn.schema"):
            outside = {m for m in _imports(module, path, set(modules))
                       if not m.startswith("zendyn.schema")}  # fmt: skip
            assert not outside, f"{module} imports {outside}"


def test_each_package_says_what_lives_there_and_what_it_may_import() -> None:
    for module, path in _modules().items():
        if path.name == "__init__.py":
            doc = ast.get_docstring(ast.parse(path.read_text())) or ""
            assert "import" in doc, f"{module}: its docstring does not say what it may import"


def test_the_check_finds_an_import_that_reaches_up(tmp_path: Path) -> None:
    """The walk sees imports inside functions and relative ones."""
    path = tmp_path / "state.py"
    path.write_text("def f():\n    from ..cli import main\n    from zendyn.deploy import spawn\n")
    known = {"zendyn.actors.cli", "zendyn.deploy.spawn"}
    assert _imports("zendyn.actors.core.state", path, known) >= known


def test_no_package_holds_more_than_fifteen_modules() -> None:
    """A folder says where a module belongs only while it stays small (docs/architecture.md)."""
    folders: dict[Path, int] = {}
    for path in _modules().values():
        if path.name != "__init__.py":
            folders[path.parent] = folders.get(path.parent, 0) + 1
    crowded = {str(f.relative_to(ROOT)): n for f, n in folders.items() if n > 15}
    assert folders and not crowded, crowded


def _in_zenoh_threads(path: Path) -> list[int]:
    """The lines of `path` that give Zenoh a callback to run in its own threads
    (`indirect=False`): CPython's finalization aborts the process if one runs then."""
    return [node.lineno for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.keyword) and node.arg == "indirect"
            and isinstance(node.value, ast.Constant) and node.value.value is False]  # fmt: skip


def test_no_module_runs_python_in_zenoh_s_own_threads(tmp_path: Path) -> None:
    """docs/runtime.md: every callback zendyn gives Zenoh runs in a Python thread of
    Zenoh's default; the check finds one that would not."""
    found = {m: lines for m, path in _modules().items() if (lines := _in_zenoh_threads(path))}
    assert found == {}
    bad = tmp_path / "bad.py"
    bad.write_text("import zenoh\n\nzenoh.handlers.Callback(print, indirect=False)\n")
    assert _in_zenoh_threads(bad) == [3]
