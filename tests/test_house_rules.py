"""House rules: package boundaries and the CI/README contract.

- ``swarm`` and ``ppo`` use only names that ``graphblocks/__init__.py`` exports;
  ``ppo`` uses only names that ``swarm/__init__.py`` exports; ``graphblocks`` imports neither.
- No import cycles between the modules of ``graphblocks``, ``swarm`` and ``ppo`` (imports inside
  functions included): each module sits above the ones it imports.
- ``.ci/run`` calls exactly the README's test command.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path
from typing import Sequence

import pytest

ROOT = Path(__file__).resolve().parents[1]


def python_files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def public_names(package: str) -> set[str]:
    return set(importlib.import_module(package).__all__)


def require_package(package: str) -> None:
    if not (ROOT / package / "__init__.py").is_file():
        pytest.skip(f"{package}/ does not exist yet")


def violations(path: Path, package: str, allowed: set[str]) -> list[str]:
    """Every use of ``package`` in ``path`` that reaches past its ``__all__``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases: set[str] = set()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == package:
                    aliases.add(a.asname or a.name)
                elif a.name.startswith(package + "."):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: import {a.name}")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.startswith(package + "."):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: from {node.module} import ...")
            elif node.module == package:
                for a in node.names:
                    if a.name not in allowed:
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {a.name} is not in {package}.__all__")
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr not in allowed
        ):
            found.append(
                f"{path.relative_to(ROOT)}:{node.lineno}: {node.value.id}.{node.attr} is not in {package}.__all__"
            )
    return found


@pytest.mark.parametrize("user", ["swarm", "ppo"])
def test_users_of_graphblocks_stay_on_its_public_api(user: str) -> None:
    require_package(user)
    allowed = public_names("graphblocks")
    bad = [v for f in python_files(user) for v in violations(f, "graphblocks", allowed)]
    assert not bad, "\n".join(bad)


def test_ppo_uses_only_the_public_api_of_swarm() -> None:
    require_package("ppo")
    require_package("swarm")
    allowed = public_names("swarm")
    bad = [v for f in python_files("ppo") for v in violations(f, "swarm", allowed)]
    assert not bad, "\n".join(bad)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


@pytest.mark.parametrize("other", ["swarm", "ppo"])
def test_graphblocks_imports_neither_swarm_nor_ppo(other: str) -> None:
    bad = [
        f"{f.relative_to(ROOT)}:{line}: imports {name}"
        for f in python_files("graphblocks")
        for line, name in imported_modules(f)
        if name == other or name.startswith(other + ".")
    ]
    assert not bad, "\n".join(bad)


def test_checker_catches_a_private_import(tmp_path: Path) -> None:
    # The checker itself must be able to fail.
    f = ROOT / "tests" / "_tmp_rule_probe.py"
    f.write_text(
        "import graphblocks as gb\n"
        "from graphblocks.graphs import GraphsTuple\n"
        "from graphblocks import _private\n"
        "gb.secret\n"
    )
    try:
        bad = violations(f, "graphblocks", public_names("graphblocks"))
    finally:
        f.unlink()
    assert len(bad) == 3, bad


def test_every_exported_name_exists() -> None:
    for package in ("graphblocks", "swarm", "ppo"):
        if not (ROOT / package / "__init__.py").is_file():
            continue
        module = importlib.import_module(package)
        for name in getattr(module, "__all__", []):
            assert hasattr(module, name), f"{package}.__all__ names {name!r}, which the package does not define"


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    command = ci[-1].strip()
    assert "pytest" in command, f"the last line of .ci/run should be the test command, got {command!r}"
    readme = (ROOT / "README.md").read_text()
    assert command in readme, f"README.md does not show the test command that CI runs: {command!r}"


# ----------------------------------------------------------------------------- lean install

# Modules `import graphblocks` must not pull in (beyond what `import torch` itself loads): the RL stack,
# optional interop, the test tools.
NOT_IMPORTED_BY_GRAPHBLOCKS = (
    "gymnasium",
    "matplotlib",
    "PIL",
    "tqdm",
    "swarm",
    "ppo",
    "torch_geometric",
    "networkx",
    "hypothesis",
    "pytest",
    "tensorboard",
    "attrs",
    "attr",
)


def test_importing_graphblocks_imports_no_rl_or_optional_package():
    import json
    import subprocess
    import sys

    probe = (
        "import sys, json, torch; before = set(sys.modules); import graphblocks, graphblocks.testing; "
        "new = {m.split('.')[0] for m in set(sys.modules) - before}; "
        f"print(json.dumps(sorted(new & set({list(NOT_IMPORTED_BY_GRAPHBLOCKS)!r}))))"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == [], f"import graphblocks imported {out.stdout.strip()}"


def _top_level_imports(package: str) -> set[str]:
    """Third-party top-level modules imported at module level (not inside functions) by ``package``."""
    import sys

    found = set()
    for path in python_files(package):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in tree.body:  # module level only: lazy imports inside functions are optional
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            found |= {n.split(".")[0] for n in names}
    return {n for n in found if n not in sys.stdlib_module_names and n not in ("graphblocks", "__future__")}


def test_graphblocks_dependencies_are_exactly_what_it_imports():
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0].replace("-", "_") for d in project["dependencies"]}
    # graphblocks.testing's strategies import hypothesis at module level; it is the `testing` extra.
    imported = _top_level_imports("graphblocks") - {"hypothesis"}
    assert imported == declared, f"graphblocks imports {sorted(imported)} but pyproject declares {sorted(declared)}"
    assert "hypothesis>=6.80" in project["optional-dependencies"]["testing"]


@pytest.mark.parametrize("module", ["graphblocks", "graphblocks.testing"])
def test_every_public_name_of_graphblocks_is_in_the_docs_table(module: str) -> None:
    table = (ROOT / "docs" / "graphblocks.md").read_text().split("## Public names", 1)[1]
    missing = [n for n in importlib.import_module(module).__all__ if f"| `{n}` |" not in table]
    assert not missing, f"docs/graphblocks.md 'Public names' lacks rows for {missing}"


# ----------------------------------------------------------------------------- no import cycles

CYCLE_PACKAGES = ("graphblocks", "swarm", "ppo")


def module_files(root: Path, packages: Sequence[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every module of ``packages`` under ``root``."""
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def import_graph(root: Path, packages: Sequence[str] = CYCLE_PACKAGES) -> dict[str, dict[str, int]]:
    """``module -> {imported module: line}`` over every ``import`` statement, at module level or inside
    functions (``importlib`` calls are not seen).

    Importing ``a.b.c`` runs ``a`` and ``a.b`` too, so those count, except the importer's own parent
    packages (already being imported when it runs); ``from . import name`` of a package attribute
    counts as importing that package's ``__init__``.
    """
    modules = module_files(root, packages)
    return {name: imports_of(name, path, set(modules)) for name, path in modules.items()}


def imports_of(name: str, path: Path, modules: set[str]) -> dict[str, int]:
    """The modules (of ``modules``) that module ``name`` in ``path`` imports, with the line of the first import."""
    is_package = path.name == "__init__.py"
    parents = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)} | ({name} if is_package else set())
    edges: dict[str, int] = {}

    def add(target: str, line: int, explicit: bool) -> None:
        parts = target.split(".")
        for i in range(1, len(parts) + 1):
            module = ".".join(parts[:i])
            implicit_parent = module in parents and not (explicit and i == len(parts))
            if module in modules and module != name and not implicit_parent:
                edges.setdefault(module, line)

    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name, node.lineno, explicit=True)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = name.split(".") if is_package else name.split(".")[:-1]
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            submodules = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
            add(base, node.lineno, explicit=len(submodules) < len(node.names))  # names of base itself
            for module in submodules:
                add(module, node.lineno, explicit=True)
    return edges


def import_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) through every strongly connected group of modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for group in groups:  # a shortest path from the group's first module back to itself
        start, members = group[0], set(group)
        paths = {start: [start]}
        frontier = [start]
        cycle = None
        while frontier and cycle is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        cycle = paths[v] + [start]
                        break
                    if w in members and w not in paths:
                        paths[w] = paths[v] + [w]
                        nxt.append(w)
                if cycle:
                    break
            frontier = nxt
        cycles.append(cycle)
    return cycles


def describe_cycle(cycle: list[str], graph: dict[str, dict[str, int]]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_no_import_cycles_between_modules() -> None:
    graph = import_graph(ROOT)
    assert {"graphblocks", "swarm.env", "ppo.train"} <= set(graph)
    cycles = import_cycles(graph)
    assert not cycles, "import cycles (break them: move the shared part into a module both import):\n" + "\n".join(
        describe_cycle(c, graph) for c in cycles
    )


def test_cycle_checker_sees_function_level_and_package_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .a import A\nfrom . import sub\n")
    (pkg / "a.py").write_text("A = 1\ndef f():\n    from .b import B\n")  # inside a function
    (pkg / "b.py").write_text("from pkg.a import A\nB = 2\n")
    (pkg / "sub" / "__init__.py").write_text("from .c import C\n")
    (pkg / "sub" / "c.py").write_text("C = 3\n")
    (pkg / "d.py").write_text("import pkg.sub.c\n")  # runs pkg.sub's __init__ too
    (pkg / "e.py").write_text("from .sub import C\n")
    graph = import_graph(tmp_path, ["pkg"])
    assert graph["pkg.sub.c"] == {} and graph["pkg.a"] == {"pkg.b": 3}  # a submodule does not import its parents
    assert set(graph["pkg.d"]) == {"pkg.sub", "pkg.sub.c"} and set(graph["pkg.e"]) == {"pkg.sub"}
    assert import_cycles(graph) == [["pkg.a", "pkg.b", "pkg.a"]]
    (pkg / "sub" / "c.py").write_text("def g():\n    from pkg import A\n")  # the package's own __init__
    assert sorted(import_cycles(import_graph(tmp_path, ["pkg"]))) == [
        ["pkg", "pkg.sub", "pkg.sub.c", "pkg"],
        ["pkg.a", "pkg.b", "pkg.a"],
    ]
