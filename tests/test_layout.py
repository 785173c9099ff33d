"""The shape of the code (issue 18): no import circles, no module over 400
lines, no module reaching into another's private names, the README's table
of what is where matching the tree, and `rafting-cluster status` loading
neither the supervisor nor uvloop."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("rafting", "cluster")
MAX_LINES = 400


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


MODULES = _modules()


def _module_of(name: str) -> str | None:
    """The project module a dotted name lives in (a name imported from a module, or a module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(path: Path) -> set[str]:
    """Every project module `path` imports, at any depth of its code (a lazy import is still a dependency)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {m for a in node.names if (m := _module_of(a.name))}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {m for a in node.names if (m := _module_of(f"{node.module}.{a.name}"))}
    return out


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return circles


def test_no_import_circles():
    edges = {m: _imports(p) - {m} for m, p in MODULES.items()}
    # A package's __init__ that re-exports its own modules is not a circle with them.
    for m in edges:
        edges[m] = {d for d in edges[m] if not (MODULES[d].name == "__init__.py" and m.startswith(d + "."))}
    assert _circles(edges) == []


def test_the_circle_finder_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _sources() -> list[Path]:
    return sorted([*MODULES.values(), *(REPO / "scripts").glob("*.py")])


def test_no_module_over_400_lines():
    long = {str(p.relative_to(REPO)): n for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def _private_reaches(path: Path) -> list[str]:
    """`from m import _x`, or `m._x` on an imported project module m, in `path`."""
    tree = ast.parse(path.read_text())
    module_names: dict[str, str] = {}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    found.append(f"{node.lineno}: from {node.module} import {a.name}")
                if f"{node.module}.{a.name}" in MODULES:
                    module_names[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in MODULES and a.asname:
                    module_names[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in module_names
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            found.append(f"{node.lineno}: {node.value.id}.{node.attr}")
    return found


def test_no_module_imports_another_modules_private_names():
    reaches = {str(p.relative_to(REPO)): r for p in _sources() if (r := _private_reaches(p))}
    assert reaches == {}


def test_the_private_name_finder_finds_one(tmp_path):
    path = tmp_path / "x.py"
    path.write_text("from cluster.cli import control\nfrom rafting.settings import _table\ncontrol._stale_pid(1)\n")
    assert _private_reaches(path) == ["2: from rafting.settings import _table", "3: control._stale_pid"]


def _table_paths() -> list[str]:
    readme = (REPO / "README.md").read_text()
    table = readme.split("## What is here", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `([^`]+)` \|", table, flags=re.M)


def test_the_readmes_table_names_paths_that_exist_and_every_package():
    paths = _table_paths()
    assert [p for p in paths if not (REPO / p).exists()] == []
    packages = {str(p.parent.relative_to(REPO)) + "/" for p in MODULES.values() if p.name == "__init__.py"}
    assert sorted(pkg for pkg in packages if not any(row.rstrip("/") + "/" == pkg for row in paths)) == []


def test_the_registry_names_each_verb_where_it_is_defined():
    import argparse
    import importlib

    from cluster.cli.registry import GROUPS
    from cluster.cli.verbs import Verbs

    for group, verbs in GROUPS.items():
        parser = argparse.ArgumentParser()
        subparsers = parser.add_subparsers()
        importlib.import_module(f"cluster.cli.{group}").add_verbs(Verbs(subparsers))
        assert tuple(subparsers.choices) == verbs, group


def test_every_user_error_the_cli_maps_to_exit_2_exists():
    import importlib

    from cluster.cli import USER_ERRORS

    for module, name in USER_ERRORS:
        assert issubclass(getattr(importlib.import_module(module), name), Exception), (module, name)


@pytest.mark.parametrize("argv, not_loaded", [
    (["status", "--run-dir", "/nonexistent"], ("cluster.supervisor", "uvloop", "numpy", "rafting.agent")),
    (["events", "/nonexistent"], ("cluster.supervisor", "uvloop")),
])
def test_status_and_the_reading_verbs_load_neither_the_supervisor_nor_uvloop(argv, not_loaded):
    code = ("import sys\nfrom cluster.cli import main\nmain(%r)\n"
            "print(sorted(m for m in sys.modules if m.startswith(%r)))" % (argv, not_loaded))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stderr
