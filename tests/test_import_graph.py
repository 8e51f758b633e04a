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


# ------------------------------------------------------------------ no import cycle
def _module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _all_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules ``path`` imports anywhere in it: at the top, inside functions (lazy)
    and under ``if TYPE_CHECKING`` (``from a.b import c`` imports ``a.b``, and ``a.b.c`` when
    that is a module; relative imports resolved)."""
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[:len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in out if m in modules and m != me}


def _graph() -> dict[str, set[str]]:
    paths = [p for pkg in PACKAGES for p in _modules(pkg)]
    modules = {_module_name(p) for p in paths}
    return {_module_name(p): _all_imports(p, modules) for p in paths}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # iterative enough for this graph's depth (< 50)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle_and_only_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_the_graph_sees_lazy_and_type_checking_imports():
    graph = _graph()
    assert "hil.bench" in graph["hil.cli"]  # imported inside the command functions only
    assert "hil.live.session" in graph["hil.bench"]  # imported when a live view starts


def test_no_import_cycle_lazy_and_type_checking_imports_included():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_test_would_see_the_old_bench_cycle():
    """The cycle hil.bench -> hil.live.session -> hil.param_server -> hil.params -> hil.bench
    (a TYPE_CHECKING import closed it) is one the graph finds."""
    graph = _graph()
    graph["hil.params"] = graph["hil.params"] | {"hil.bench"}
    old = {"hil.bench", "hil.live.session", "hil.param_server", "hil.params"}
    assert any(old <= set(c) for c in _cycles(graph))


# ------------------------------------------------------------------ declared dependencies
def _third_party_imports(path: Path) -> tuple[set[str], set[str]]:
    """(imported at module level, imported only inside a function or a TYPE_CHECKING block):
    top-level names of the modules that are neither the standard library nor the project's."""
    import sys

    ours = set(PACKAGES) | {"tools"}
    eager: set[str] = set()
    lazy: set[str] = set()

    def visit(node: ast.AST, deferred: bool) -> None:
        for child in ast.iter_child_nodes(node):
            d = deferred or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                d = True
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                names = [child.module]
            for n in names:
                top = _top(n)
                if top not in sys.stdlib_module_names and top not in ours and top != "__future__":
                    (lazy if d else eager).add(top)
            visit(child, d)

    visit(ast.parse(path.read_text(encoding="utf-8")), False)
    return eager, lazy - eager


def _requirement_names(specs: list[str]) -> set[str]:
    import re

    return {re.split(r"[\s\[<>=!~;]", s, maxsplit=1)[0].lower().replace("_", "-") for s in specs}


def test_every_imported_library_is_a_declared_dependency():
    """A module-level import of the installed packages is in ``project.dependencies`` (a plain
    ``pip install .`` runs every command); one made only inside a function may come from an
    extra (an optional feature: Dask, the Robotics Toolbox). Import names are mapped to their
    distributions by the installed metadata (``can`` → python-can)."""
    import importlib.metadata as md
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    main = _requirement_names(cfg["dependencies"])
    extras = set().union(*(_requirement_names(v) for v in cfg["optional-dependencies"].values()))
    dists = {k: {d.lower().replace("_", "-") for d in v} for k, v in md.packages_distributions().items()}
    missing = []
    for pkg in PACKAGES:
        for path in _modules(pkg):
            eager, lazy = _third_party_imports(path)
            base = main | {"pytest"} if path.name == "pytest_plugin.py" else main  # loaded by pytest only
            for name, allowed in [(n, base) for n in eager] + [(n, base | extras) for n in lazy]:
                if not dists.get(name, {name}) & allowed:
                    missing.append(f"{path.relative_to(ROOT)}: {name} ({sorted(dists.get(name, {name}))})")
    assert not missing, missing
