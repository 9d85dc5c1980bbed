"""The package's layers (docs/architecture.md): no import circle between modules, and no
import from a lower layer to a higher one. Every import counts, also inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "adaptid"

# bottom first; a module may import its own layer and the layers below it
LAYERS = ("model", "observer", "simulation", "inputs", "identify", "outputs", "apps")
BASE = {"adaptid", "adaptid.errors", "adaptid.limits", "adaptid.threads"}  # importable from every layer


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> set[str]:
    """The adaptid modules a file imports (absolute names; `from . import x` resolved)."""
    return imports_of(path.read_text(encoding="utf-8"), module_name(path), path.name == "__init__.py")


def imports_of(text: str, name: str, is_package: bool = False) -> set[str]:
    package = name if is_package else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "adaptid")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "adaptid":
                continue
            for a in node.names:  # `from adaptid.x import y` may name the module adaptid.x.y
                sub = f"{target}.{a.name}"
                found.add(sub if (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists()
                          or (PACKAGE.parent / sub.replace(".", "/")).is_dir() else target)
    return found


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
GRAPH = {m: {i for i in imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_module_is_in_a_layer():
    loose = [m for m in MODULES if layer(m) is None and m not in BASE and m != "adaptid.__main__"]
    assert loose == [], f"modules outside the layers {LAYERS}: {loose}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_from_a_lower_layer_to_a_higher_one(module):
    if layer(module) is None:
        return
    up = upward(module, GRAPH[module])
    assert up == [], f"{module} (layer {LAYERS[layer(module)]}) imports {up} from a higher layer"


def test_no_import_circles():
    # the top-level package re-exports everything; it is a face, not a layer
    graph = {m: {i for i in e if i != "adaptid" and not i.endswith(".__init__")} for m, e in GRAPH.items() if m != "adaptid"}
    state: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                circles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert circles == [], "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_the_backends_do_not_import_each_other():
    ref, comp = "adaptid.observer.reference", "adaptid.observer.compiled"
    assert comp not in GRAPH[ref] and ref not in GRAPH[comp]


def upward(module: str, imported: set[str]) -> list[str]:
    own = layer(module)
    return sorted(i for i in imported if i not in BASE and (layer(i) is None or layer(i) > own))


def test_the_checker_sees_an_upward_import_inside_a_function():
    # the rule can fail: a model module that imports the pipeline on use is caught
    text = "def f():\n    from ..identify import pipeline\n    from ..errors import DataError\n"
    found = imports_of(text, "adaptid.model.structure")
    assert found == {"adaptid.identify.pipeline", "adaptid.errors"}
    assert upward("adaptid.model.structure", found) == ["adaptid.identify.pipeline"]
