"""property: the package's imports point one way (down the layers) and never loop.

Walks every module of ``pipeline/`` with :mod:`ast`, counting every import wherever it
is written (module level, inside functions, under ``TYPE_CHECKING``), and checks that

- no module imports, directly or through others, a module that imports it back;
- no module imports from a layer above its own, and ``grid`` and ``search`` (siblings)
  do not import each other;
- inside ``pipeline.model`` the modules follow the workflow order of its face.

Run it alone to print the layers: ``python -m tests.test_layers``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pipeline"

LAYERS: list[tuple[str, ...]] = [
    ("pipeline", "pipeline.errors", "pipeline._arrays"),
    ("pipeline.model",),
    ("pipeline.metrics", "pipeline.evaluate", "pipeline.options"),
    ("pipeline.storage", "pipeline.objstore", "pipeline.cluster", "pipeline._worker"),
    ("pipeline.grid", "pipeline.search"),
    ("pipeline.plots",),
    ("pipeline.cli", "pipeline.__main__"),
]
"""Bottom up. A module belongs to the layer of its longest listed prefix."""

SIBLINGS = [("pipeline.grid", "pipeline.search")]

MODEL_ORDER = ["parameters", "units", "section", "symmetric", "basis", "blade", "assembly",
               "kernels", "secular",
               "spectra", "bending", "excitation", "coupled", "solver"]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imported(name: str) -> Iterator[str]:
    """The pipeline modules ``name`` imports (a ``from X import y`` of a submodule y
    counts as importing X.y)."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "pipeline":
                    yield alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == "pipeline":
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                yield sub if sub in MODULES else node.module


def layer(name: str) -> int:
    best, at = -1, -1
    for i, members in enumerate(LAYERS):
        for prefix in members:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best:
                best, at = len(prefix), i
    assert at >= 0, f"{name} is in no layer: add it to LAYERS"
    return at


GRAPH = {name: sorted(set(imported(name)) - {name}) for name in MODULES}


def test_every_import_resolves_to_a_module() -> None:
    for name, deps in GRAPH.items():
        for dep in deps:
            assert dep in MODULES, f"{name} imports {dep}, which is not a module"


def test_no_import_loops() -> None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(name: str) -> None:
        state[name] = 1
        stack.append(name)
        for dep in GRAPH[name]:
            if dep == "pipeline":  # the face imports nothing eagerly (lazy __getattr__)
                continue
            if state.get(dep) == 1:
                loop = [*stack[stack.index(dep):], dep]
                pytest.fail("import loop: " + " -> ".join(loop))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[name] = 2

    for name in GRAPH:
        if name not in state:
            visit(name)


def test_face_imports_nothing_eagerly() -> None:
    assert GRAPH["pipeline"] == [], "pipeline/__init__.py must stay lazy"


def test_imports_point_down() -> None:
    for name, deps in GRAPH.items():
        for dep in deps:
            assert layer(dep) <= layer(name), (
                f"{name} (layer {layer(name)}) imports {dep} (layer {layer(dep)}), "
                "a layer above its own")


def test_siblings_do_not_import_each_other() -> None:
    for a, b in SIBLINGS:
        for name, deps in GRAPH.items():
            for x, y in ((a, b), (b, a)):
                if name == x or name.startswith(x + "."):
                    bad = [d for d in deps if d == y or d.startswith(y + ".")]
                    assert not bad, f"{name} imports {bad}: {x} and {y} are siblings"


def test_model_follows_its_workflow_order() -> None:
    rank = {f"pipeline.model.{m}": i for i, m in enumerate(MODEL_ORDER)}
    assert set(rank) == {n for n in MODULES if n.startswith("pipeline.model.")}
    for name, i in rank.items():
        for dep in GRAPH[name]:
            if dep in rank:
                assert rank[dep] < i, f"{name} imports {dep}, which comes later"


def test_exceptions_live_in_one_module() -> None:
    for name, path in MODULES.items():
        if name == "pipeline.errors":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                bases = {b.id for b in node.bases if isinstance(b, ast.Name)}
                assert not bases & {"Exception", "ValueError", "RuntimeError"}, (
                    f"{name}.{node.name} is an exception: define it in pipeline/errors.py")


if __name__ == "__main__":
    for i in range(len(LAYERS)):
        mods = sorted(n for n in MODULES if layer(n) == i)
        print(f"layer {i}: " + ", ".join(mods))
