"""The layering of docs/architecture.md, checked on the source: who may import whom, no cycles, a light contract.

Imports are read with ``ast`` from every module of the four packages, function-level ones included
(a lazy import is still a dependency) and those under ``if TYPE_CHECKING:`` too (a type name is one: the
layers hold for it as well).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("harness", "controller", "plant_sim", "fr3_bridge")

# what each part may import from the project (besides itself); the table in docs/architecture.md
ALLOWED: dict[str, set[str]] = {
    "harness.contract": set(),
    "harness.model": {"harness.contract"},
    "harness.transport": {"harness.contract"},
    "harness.log": {"harness.contract", "harness.transport"},
    "harness.plant": {"harness.contract", "harness.model", "harness.transport"},
    "harness.evaluate": {"harness.contract", "harness.model", "harness.log"},
    "harness.present": {"harness.contract", "harness.model", "harness.log", "harness.evaluate"},
    "harness.run": {"harness.contract", "harness.model", "harness.transport", "harness.log", "harness.evaluate",
                    "harness.present"},
    "harness.cli": {"harness", "controller"},
    "controller": {"harness.contract", "harness.model", "harness.transport", "harness.log"},
    "plant_sim": {"harness.contract", "harness.model", "harness.transport", "harness.plant"},
    "fr3_bridge": {"harness.contract", "harness.model", "harness.transport", "harness.plant"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(tree: ast.AST, modules: set[str]) -> set[str]:
    """Modules imported; ``from pkg import sub`` names ``pkg.sub`` when that is a module (importing a
    submodule initialises its package anyway: that edge is not a dependency of ours)."""
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & modules
            out.update(subs)
            if len(subs) < len(node.names):  # some names are attributes of the module itself
                out.add(node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    modules = {_module_name(p): p for p in files}
    graph = {}
    for name, path in modules.items():
        deps = _imports(ast.parse(path.read_text(), str(path)), set(modules))
        # keep imports of project modules; `from pkg import name` counts only when name is a module
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


GRAPH = _graph()


def _part(module: str) -> str:
    for part in sorted(ALLOWED, key=len, reverse=True):
        if module == part or module.startswith(part + "."):
            return part
    return module


def test_every_module_belongs_to_a_layer():
    assert {m for m in GRAPH if _part(m) not in ALLOWED} <= {"harness"}, "add new packages to ALLOWED and the docs"


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_each_part_imports_only_what_its_layer_allows(part):
    bad = []
    for m, deps in GRAPH.items():
        if _part(m) != part:
            continue
        for d in deps:
            dp = _part(d)
            ok = dp == part or any(dp == a or dp.startswith(a + ".") for a in ALLOWED[part])
            if not ok:
                bad.append(f"{m} imports {d}")
    assert not bad, "\n".join(bad)


def test_no_harness_module_imports_a_controller_and_processes_never_import_each_other():
    for m, deps in GRAPH.items():
        if m.startswith("harness.") and not m.startswith("harness.cli"):
            assert not [d for d in deps if d.split(".")[0] == "controller"], m
        for a, b in (("controller", "plant_sim"), ("controller", "fr3_bridge"), ("plant_sim", "fr3_bridge")):
            if m.split(".")[0] in (a, b):
                other = b if m.split(".")[0] == a else a
                assert not [d for d in deps if d.split(".")[0] == other], f"{m} imports {other}"


def test_no_import_cycles():
    # Tarjan's strongly connected components; any component of two or more modules is a cycle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
            if w not in index:
                strong(w)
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
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in GRAPH:
        if v not in index:
            strong(v)
    assert not cycles, cycles


def test_the_graph_is_read_at_all():
    # the rules above pass vacuously on an empty graph: make sure known edges are there
    assert "harness.contract.wire" in GRAPH["harness.transport.node"]
    assert "controller.factory" in GRAPH["controller.process"]
    assert any(d.startswith("controller") for d in GRAPH["harness.cli.tools"])


def test_a_type_name_imported_under_type_checking_is_a_dependency_too():
    src = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from harness.run.executor import JobResult\n"
    assert "harness.run.executor" in _imports(ast.parse(src), set(GRAPH))


def test_the_contract_imports_without_mujoco_pinocchio_or_torch():
    code = ("import sys\n"
            "import harness.contract.wire, harness.contract.vocabulary, harness.contract.scenario, "
            "harness.contract.paths, harness.contract.reference, harness.contract.controllers, harness.contract.errors\n"
            "from harness.contract.scenario import parse_scenario\n"
            "parse_scenario(open('scenarios/default.yaml').read(), resolve_controller=False)\n"
            "heavy = [m for m in ('mujoco', 'pinocchio', 'torch', 'zenoh', 'mcap', 'matplotlib') if m in sys.modules]\n"
            "print(','.join(heavy))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"the contract pulled in {out.stdout.strip()}"
