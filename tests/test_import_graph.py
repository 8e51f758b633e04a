"""The dependency direction of the packages, read from the sources: ``hil`` → ``controller``,
``plant_fmu``; ``plant_fmu`` → only the two leaf modules of ``controller`` (errors, config files);
``controller`` → neither, nor a clock, threads or I/O libraries; nothing imports ``tools/``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "plant_fmu", "hil")


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_package_imports_tools(package):
    for path in _modules(package):
        assert "tools" not in {_top(n) for n in _imports(path)}, path


def test_controller_imports_no_other_package_nor_clock_threads_or_io():
    banned = {"hil", "plant_fmu", "tools", "time", "threading", "can", "serial", "fmpy", "socket", "subprocess"}
    for path in _modules("controller"):
        assert not {_top(n) for n in _imports(path)} & banned, path


def test_plant_fmu_uses_only_the_leaf_modules_of_controller():
    for path in _modules("plant_fmu"):
        names = _imports(path)
        assert not {_top(n) for n in names} & {"hil", "tools"}, path
        assert {n for n in names if _top(n) == "controller"} <= {"controller.errors", "controller.config_file"}, path


def test_the_leaf_modules_import_nothing_of_the_project():
    for leaf in ("controller/errors.py", "controller/config_file.py"):
        assert not {_top(n) for n in _imports(ROOT / leaf)} & {"controller", "hil", "plant_fmu", "tools"}, leaf


def test_the_emulator_imports_no_backend_nor_the_bench():
    """The emulator stands alone: nothing under hil/emulator imports the client side (lazy and
    TYPE_CHECKING imports included: every import statement of the file is read)."""
    files = _modules("hil/emulator")
    assert files
    for path in files:
        names = _imports(path)
        assert not {n for n in names if n.split(".")[:2] in (["hil", "backends"], ["hil", "io"], ["hil", "bench"])}, path


def test_the_installed_packages_do_not_include_tools():
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = cfg["tool"]["setuptools"]["packages"]
    assert not [p for p in packages if _top(p) == "tools"]
    # every package folder with Python code under the three packages is listed (nothing silently left out)
    found = {".".join(p.parent.relative_to(ROOT).parts) for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")}
    assert found <= set(packages), sorted(found - set(packages))


# ---------------------------------------------------------------------------- cycles
def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_graph(package: str) -> dict[str, set[str]]:
    """Module → the project modules it imports (every import statement: top level, lazy inside
    functions, under TYPE_CHECKING). ``from P import N`` is an edge to ``P`` (the statement runs
    the package's ``__init__``) and to ``P.N`` when that is a module."""
    paths = {_module_name(p): p for p in (ROOT / package).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        out = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name in paths)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                out |= {f"{node.module}.{a.name}" for a in node.names} & set(paths)
                out |= {node.module} & set(paths)
        graph[name] = out - {name}
    return graph


def _cycle_through(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """A shortest import cycle from ``start`` back to itself, or None."""
    from collections import deque

    prev: dict[str, str] = {}
    todo = deque([start])
    while todo:
        m = todo.popleft()
        for n in sorted(graph.get(m, ())):
            if n == start:
                path = [m]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return [start] + path[::-1][1:] + [start]
            if n not in prev and n != start:
                prev[n] = m
                todo.append(n)
    return None


@pytest.mark.parametrize("prefix", ["hil.canopen_master", "hil.emulator", "hil.backends", "hil.wire",
                                    "hil.transport"])
def test_no_import_cycle_through_the_can_and_emulator_packages(prefix):
    graph = _module_graph("hil")
    for name in sorted(graph):
        if name == prefix or name.startswith(prefix + "."):
            assert _cycle_through(graph, name) is None, " -> ".join(_cycle_through(graph, name))
