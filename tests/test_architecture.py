"""The package layers hold: every module under mzdpd/ and workflows/ is parsed (not imported)
and each of its imports, in function bodies too, is checked against three rules:

(i) no import runs upward in the layer order below (lower may not import higher);
(ii) no module imports a ``_private`` name from another package (a pipeline stage module
     counts as its own package: stages exchange files, never each other's internals);
(iii) no import cycle between packages.

Today's violations that other work is removing are listed in :data:`KNOWN_VIOLATIONS`. The
test fails on a violation not in the set, and on an entry of the set that no longer occurs,
so the set shrinks to empty as that work lands (issue 14 emptied it).

A fourth rule needs the classes themselves, so every module under mzdpd/ is imported for it:
(iv) every public exception class mzdpd defines derives from :class:`mzdpd.errors.MzdpdError`
     and every warning class from :class:`mzdpd.errors.MzdpdWarning` (the CLI maps the one base
     to exit statuses; a caller catches every mzdpd error with one class).
"""

from __future__ import annotations

import ast
import importlib
import inspect
from dataclasses import dataclass
from pathlib import Path

import pytest

from mzdpd.errors import MzdpdError, MzdpdWarning

ROOT = Path(__file__).resolve().parents[1]

#: Layers, lowest first: a module may import from its own layer and the ones before it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("mzdpd", "mzdpd.units", "mzdpd.errors", "mzdpd.interrupts"),
    ("mzdpd.kernels",),
    ("mzdpd.io",),
    ("mzdpd.analysis",),
    ("mzdpd.config",),
    ("mzdpd.mapping",),
    ("mzdpd.md",),
    ("mzdpd.model",),
    ("mzdpd.dpd",),
    ("mzdpd.estimators",),
    ("mzdpd.validation",),
    ("mzdpd.export",),
    ("mzdpd.pipeline",),
    ("mzdpd.workflows",),
    ("mzdpd.cli",),
)
LAYER = {package: rank for rank, packages in enumerate(LAYERS) for package in packages}

#: Violations allowed while other work removes them (issue 14 emptied it). An entry must still
#: occur: delete it when its violation is gone.
KNOWN_VIOLATIONS: frozenset[str] = frozenset()


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the module imported from
    name: str | None  # the name imported from it (``from target import name``), if any
    where: str  # file:line


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "workflows":
        parts = ["mzdpd", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    files = sorted((ROOT / "mzdpd").rglob("*.py")) + sorted((ROOT / "workflows").rglob("*.py"))
    return {_module_name(p): p for p in files if "__pycache__" not in p.parts}


SOURCES = _sources()


def _imports(module: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            out += [Import(module, a.name, None, where) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in SOURCES:  # ``from package import module``
                    out.append(Import(module, sub, None, where))
                else:
                    out.append(Import(module, target, alias.name, where))
    return [i for i in out if i.target.split(".")[0] == "mzdpd"]


IMPORTS = [i for module, path in SOURCES.items() for i in _imports(module, path)]


def package_of(module: str) -> str:
    """The layer package of ``module``: ``mzdpd.<x>`` (``mzdpd`` for the package itself)."""
    return ".".join(module.split(".")[:2])


def _privacy_unit(module: str) -> str:
    if module.startswith("mzdpd.pipeline.stages."):
        return module  # each stage is its own unit
    return package_of(module)


def _cycles(edges: set[tuple[str, str]]) -> list[tuple[str, ...]]:
    """The strongly connected components of more than one package (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[tuple[str, ...]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(tuple(sorted(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def violations(imports: list[Import]) -> dict[str, list[str]]:
    """Each violation of rules (i)–(iii), with the file:line of the imports behind it."""
    found: dict[str, list[str]] = {}
    edges: set[tuple[str, str]] = set()
    for i in imports:
        source, target = package_of(i.module), package_of(i.target)
        if source != target:
            edges.add((source, target))
        if LAYER.get(target, -1) > LAYER.get(source, len(LAYERS)):
            found.setdefault(f"layer: {i.module} -> {i.target}", []).append(i.where)
        private = i.name if i.name is not None else i.target.rpartition(".")[2]
        if (
            private.startswith("_")
            and not private.startswith("__")
            and _privacy_unit(i.module) != _privacy_unit(i.target)
        ):
            name = f"{i.target}.{i.name}" if i.name is not None else i.target
            found.setdefault(f"private: {i.module} -> {name}", []).append(i.where)
    for cycle in _cycles(edges):
        behind = [
            f"{i.where} ({package_of(i.module)} -> {package_of(i.target)})"
            for i in imports
            if package_of(i.module) in cycle
            and package_of(i.target) in cycle
            and package_of(i.module) != package_of(i.target)
        ]
        found[f"cycle: {', '.join(cycle)}"] = behind
    return found


def test_every_package_has_a_layer():
    packages = {package_of(m) for m in SOURCES} | {package_of(i.target) for i in IMPORTS}
    assert packages - set(LAYER) == set()


def test_no_new_violation():
    found = violations(IMPORTS)
    new = {k: v for k, v in found.items() if k not in KNOWN_VIOLATIONS}
    assert not new, "architecture violations (fix them; see layers in this file):\n" + "\n".join(
        f"{k}  [{', '.join(v[:4])}]" for k, v in sorted(new.items())
    )


def test_every_known_violation_still_occurs():
    gone = KNOWN_VIOLATIONS - set(violations(IMPORTS))
    assert not gone, "fixed: remove from KNOWN_VIOLATIONS:\n" + "\n".join(sorted(gone))


@pytest.mark.parametrize(
    ("imports", "expected"),
    [
        ([Import("mzdpd.io.x", "mzdpd.dpd.engine", None, "f:1")], "layer: mzdpd.io.x -> "),
        ([Import("mzdpd.dpd.x", "mzdpd.io.h5md", "_read", "f:1")], "private: mzdpd.dpd.x -> "),
        ([Import("mzdpd.cli", "mzdpd.workflows._stages", None, "f:1")], "private: mzdpd.cli -> "),
        (
            [
                Import("mzdpd.dpd.a", "mzdpd.estimators.b", None, "f:1"),
                Import("mzdpd.estimators.b", "mzdpd.dpd.c", None, "f:2"),
            ],
            "cycle: mzdpd.dpd, mzdpd.estimators",
        ),
    ],
)
def test_each_rule_catches_its_violation(imports, expected):
    assert any(k.startswith(expected) for k in violations(imports))


def test_allowed_imports_are_not_violations():
    allowed = [
        Import("mzdpd.dpd.engine", "mzdpd.kernels.pair_forces", None, "f:1"),  # downward
        Import("mzdpd.config.loader", "mzdpd.config.schema", "_Problem", "f:2"),  # same package
        Import("mzdpd.workflows.md", "mzdpd.workflows._stages", None, "f:3"),
    ]
    assert violations(allowed) == {}


def foreign_exceptions(classes: list[type]) -> list[str]:
    """The public exception and warning classes in ``classes`` off mzdpd's bases (rule iv).

    Private classes (``_Problem``: control flow inside one module) and ``BaseException``-only
    signals (:class:`mzdpd.interrupts.Terminated`, a ``KeyboardInterrupt``) are not errors.
    """
    out = []
    for cls in classes:
        if cls.__name__.startswith("_") or not issubclass(cls, Exception):
            continue
        base = MzdpdWarning if issubclass(cls, Warning) else MzdpdError
        if not issubclass(cls, base):
            out.append(f"{cls.__module__}.{cls.__qualname__} does not derive from {base.__name__}")
    return out


def _defined_exceptions() -> list[type]:
    classes = []
    for module in sorted(m for m in SOURCES if SOURCES[m].is_relative_to(ROOT / "mzdpd")):
        namespace = vars(importlib.import_module(module))
        classes += [
            c
            for c in namespace.values()
            if inspect.isclass(c) and issubclass(c, BaseException) and c.__module__ == module
        ]
    return classes


def test_every_error_and_warning_derives_from_the_mzdpd_bases():
    classes = _defined_exceptions()
    assert {"PairMemoryError", "InitialStateError", "MemoryKernelWarning"} <= {
        c.__name__ for c in classes
    }
    assert foreign_exceptions(classes) == []


def test_the_base_rule_catches_a_foreign_class():
    class StrayError(ValueError):
        pass

    class StrayWarning(UserWarning):
        pass

    class _Internal(ValueError):
        pass

    found = foreign_exceptions([StrayError, StrayWarning, _Internal, KeyboardInterrupt])
    assert len(found) == 2
    assert "StrayError does not derive from MzdpdError" in found[0]
    assert "StrayWarning does not derive from MzdpdWarning" in found[1]
