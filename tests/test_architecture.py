"""The dependency direction between the packages, no import circles, and which modules talk to
the solvers: read from the source (every `import`, also inside functions), not from a list.

`rccm_verify` (the core) imports neither `synthesis` nor `certify`; `certify` never imports
`synthesis` and `synthesis` never imports `certify`; nothing of the three imports `studies` (a
case study reaches certify through entry points, `certify.plugins`). Among the modules of the three packages
the import graph has no cycle. cvxpy is imported only by `certify.gain.sdp` and `certify.gain.sdp_floor`,
CasADi only by `certify.tube.geodesic` and `certify.tube.casadi_lie` (the README says so); dask
and distributed only by `certify.executor.dask_backend`.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rccm_verify", "synthesis", "certify", "studies")
SOLVER_MODULES = {"cvxpy": {"certify.gain.sdp", "certify.gain.sdp_floor"}, "casadi": {"certify.tube.geodesic", "certify.tube.casadi_lie"}}
# The optional distributed backend: dask and distributed only in the executor's dask module.
DASK_MODULES = {"dask": {"certify.executor.dask_backend"},
                "distributed": {"certify.executor.dask_backend"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of every module `path` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else \
        _module_name(path)
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    return {name: {m for m in _imports(path) if m in modules and m != name}
            for name, path in modules.items()}


def test_the_graph_is_read_from_the_tree():
    graph = _graph()
    assert "certify.pipeline" in graph and "rccm_verify.conditions.lmi" in graph["certify.sampling.evaluate"]


@pytest.mark.parametrize("importer, forbidden", [
    ("rccm_verify", ("synthesis", "certify", "studies")),
    ("certify", ("synthesis", "studies")),
    ("synthesis", ("certify", "studies")),
])
def test_dependency_direction(importer, forbidden):
    bad = [f"{mod} imports {dep}" for mod, deps in _graph().items()
           if mod.split(".")[0] == importer for dep in deps if dep.split(".")[0] in forbidden]
    assert not bad, "; ".join(sorted(bad))


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for start in sorted(graph):
        if state.get(start):
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path, state[start] = [start], 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
                state[node] = 2
            elif state.get(child) == 1:
                return path[path.index(child):] + [child]
            elif not state.get(child):
                state[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(graph[child]))))
    return None


def test_no_import_circle():
    # A package's __init__ re-exporting its own modules is not a circle of modules.
    graph = {m: {d for d in deps if not (m.count(".") == 0 and d.startswith(m + "."))}
             for m, deps in _graph().items()}
    graph = {m: {d for d in deps if d.count(".") > 0 or d not in PACKAGES} for m, deps in
             graph.items()}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_cycle_finder_finds_a_planted_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("solver", sorted(SOLVER_MODULES))
def test_only_the_named_modules_import_each_solver(solver):
    users = {_module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
             if any(m == solver or m.startswith(solver + ".") for m in _imports(p))}
    assert users == SOLVER_MODULES[solver]


@pytest.mark.parametrize("package", sorted(DASK_MODULES))
def test_only_the_dask_backend_imports_dask(package):
    users = {_module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
             if any(m == package or m.startswith(package + ".") for m in _imports(p))}
    assert users == DASK_MODULES[package]
